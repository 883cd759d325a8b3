"""`--save` of the three Rerun commands: it takes a file, and its help says where the recording goes without it."""

import pytest
import typer

from cfkit.cli import app, main

# command path -> the default file its help names (written when neither --save nor --serve is given)
COMMANDS = {("replay",): "REC.rrd", ("viz", "dataset"): "DIR.rrd", ("viz", "run"): "RUN.rrd"}


def save_option(path: tuple[str, ...]):
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]
    return next(p for p in command.params if "--save" in p.opts)


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_the_help_says_what_happens_without_save(path):
    help_text = " ".join(save_option(path).help.split())
    assert f"with neither --save nor --serve the recording goes to {COMMANDS[path]}" in help_text


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_save_without_a_file_is_a_one_line_usage_error(path, tmp_path, capsys):
    positional = {"replay": ["x.mcap"], "dataset": [str(tmp_path)], "run": [str(tmp_path), str(tmp_path)]}
    code = main([*path, *positional[path[-1]], "--save"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "'--save' requires an argument" in err, err
