"""One vocabulary of split names (`T_l`, `T_u`, `Q`, and `test` for `Q`) in every command that takes one."""

import pytest
import typer

from cfkit.cli import app, main
from cfkit.cli.defaults import library_constant
from cfkit.dataset.format import SPLIT_CODES
from cfkit.dataset.splits import SPLITS, SPLITS_HELP, split_name
from cfkit.errors import ConfigError

# Every command with a --split option, as argv before the option; the directories are empty, so a name the
# command accepts fails later, at reading them.
COMMANDS = (("eval", "{tmp}", "{tmp}"), ("viz", "dataset", "{tmp}"))


def test_names_and_alias():
    assert [split_name(name) for name in (*SPLITS, "test")] == ["T_l", "T_u", "Q", "Q"]
    assert list(SPLIT_CODES) == list(SPLITS)
    with pytest.raises(ConfigError, match="unknown split 'train'; choose from T_l, T_u, Q"):
        split_name("train")


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c[:2]))
@pytest.mark.parametrize("name", [*SPLITS, "test"])
def test_every_command_takes_every_name(command, name, tmp_path, capsys):
    code = main([part.format(tmp=tmp_path) for part in command] + ["--split", name])
    err = capsys.readouterr().err
    assert code != 0 and "unknown split" not in err and err.count("\n") == 1, err


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c[:2]))
def test_every_command_rejects_the_same_way(command, tmp_path, capsys):
    code = main([part.format(tmp=tmp_path) for part in command] + ["--split", "train"])
    err = capsys.readouterr().err
    assert code == 2 and "unknown split 'train'; choose from T_l, T_u, Q (or test, for Q)" in err, err


def test_every_split_option_says_the_same():
    # The commands read the help text from the module's source at start-up, without importing it.
    assert library_constant("cfkit.dataset.splits:SPLITS_HELP") == SPLITS_HELP
    root = typer.main.get_command(app)
    for command in (root.commands["eval"], root.commands["viz"].commands["dataset"]):
        option = next(p for p in command.params if "--split" in p.opts)
        assert SPLITS_HELP in " ".join(option.help.split())
