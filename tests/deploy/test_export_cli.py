"""`cfkit export` through the command line (registered on a fresh Typer app, as cfkit.cli registers it)."""

import json

import pytest
import typer
from typer.testing import CliRunner

from cfkit.cli import export as export_cli


@pytest.fixture()
def cli():
    app = typer.Typer()

    @app.callback()
    def _root() -> None:  # keeps `export` a subcommand, as in cfkit's app
        pass

    export_cli.register(app)
    return app


def test_export_command_writes_the_files_and_prints_a_summary(cli, tmp_path, trained_run, synthetic_dataset):
    out = tmp_path / "deploy"
    result = CliRunner().invoke(cli, ["export", str(trained_run), "--out", str(out), "--calib",
                                      str(synthetic_dataset)])
    assert result.exit_code == 0, result.output
    assert "P30 float / int8" in result.output and "GAP8 estimate" in result.output
    report = json.loads((out / "export.json").read_text())
    assert report["blob"]["crc32"] in result.output
    again = CliRunner().invoke(cli, ["export", str(trained_run), "--out", str(out), "--calib",
                                     str(synthetic_dataset)])
    assert again.exit_code != 0  # an existing output directory needs --force


def test_bad_input_fails_before_creating_the_output(cli, tmp_path, trained_run):
    from cfkit.errors import InputError

    out = tmp_path / "never"
    result = CliRunner().invoke(cli, ["export", str(trained_run), "--out", str(out), "--calib", str(tmp_path)])
    assert isinstance(result.exception, InputError) and "not a dataset directory" in str(result.exception)
    assert not out.exists()


def test_help_has_an_example(cli):
    result = CliRunner().invoke(cli, ["export", "--help"])
    assert result.exit_code == 0 and "Example: cfkit export" in result.output
