"""Help pages in words a person reads: metavars, no type placeholders, descriptions wrapped to the terminal."""

import re

import pytest

from cfkit.cli import main
from cfkit.cli.help import reflow
from tests.cli.test_cli import all_commands

# Typer's own placeholders: `<bool>`, `<path>`, `<list[Path]>`, a required argument as `{path}`.
PLACEHOLDER = re.compile(r"<(bool|int|float|str|path|Path|list\[[^>]*\]|[a-z]+ range)>|\{[a-z_]+\}|<list\[")


@pytest.mark.parametrize("command", all_commands(), ids=lambda c: " ".join(c) or "cfkit")
def test_no_help_page_shows_a_type_placeholder_or_cuts_a_word(capsys, monkeypatch, command):
    monkeypatch.setenv("COLUMNS", "80")
    assert main([*command, "--help"]) == 0
    out = capsys.readouterr().out
    assert PLACEHOLDER.findall(out) == []
    assert "…" not in out  # rich cuts a word longer than its column: reword the help


def test_arguments_and_options_show_what_to_give(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "120")
    main(["eval", "--help"])
    out = capsys.readouterr().out
    assert "Usage: cfkit eval [OPTIONS] RUN DATASET" in out
    main(["train", "--help"])
    out = capsys.readouterr().out
    assert re.search(r"--out +RUN ", out) and re.search(r"--epochs +N ", out)
    assert re.search(r"--resume +Continue", out)  # a switch: no placeholder between the flag and its help
    main(["track-report", "--help"])
    assert "Usage: cfkit track-report [OPTIONS] FILE.mcap..." in capsys.readouterr().out


def test_a_description_wraps_to_the_terminal_not_at_the_source_lines(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    main(["record", "--help"])
    out = capsys.readouterr().out
    # In the source the line breaks after "the LED"; on a wide terminal the sentence goes on.
    assert "observer motion with the LED schedule, record everything" in out


def test_reflow_joins_the_lines_of_each_paragraph():
    assert reflow("First line\n    of one.\n\n    Second\n    paragraph.") == "First line of one.\n\nSecond paragraph."
    assert reflow(None) is None
