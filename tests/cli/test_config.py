"""`--config FILE.yaml`: option values from a file, the command line over them, and the effective config written."""

from __future__ import annotations

import yaml

from cfkit.cli import main


def run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def write(path, text):
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_a_config_value_is_used_and_the_command_line_overrides_it(capsys, tmp_path, tiny_dataset):
    config = write(tmp_path / "train.yaml", f"dataset: {tiny_dataset}\nstrategy: bas\nepochs: 3\n")
    code, out, err = run(capsys, "train", "--config", config, "--dry-run")
    assert code == 0, err
    assert "bas:" in out and "x 3 epochs" in out  # both from the file
    code, out, err = run(capsys, "train", "--config", config, "--epochs", "5", "--dry-run")
    assert code == 0, err
    assert "bas:" in out and "x 5 epochs" in out  # the command line wins over the file


def test_keys_take_dashes_or_underscores(capsys, tmp_path, tiny_dataset):
    config = write(tmp_path / "train.yaml", f"dataset: {tiny_dataset}\nlabeled-fraction: 0.5\nsubset_seed: 3\n")
    code, _, err = run(capsys, "train", "--config", config, "--dry-run")
    assert code == 0, err


def test_an_unknown_key_is_a_one_line_error_with_a_suggestion(capsys, tmp_path):
    config = write(tmp_path / "train.yaml", "dataset: data\nlabled: 120\n")
    code, _, err = run(capsys, "train", "--config", config, "--dry-run")
    assert code != 0 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "unknown option 'labled' of cfkit train; did you mean labeled" in err and "train.yaml" in err


def test_a_bad_type_is_a_one_line_error_naming_the_file_and_the_option(capsys, tmp_path):
    config = write(tmp_path / "gen.yaml", "sequences: many\n")
    code, _, err = run(capsys, "sim", "generate", "--config", config, "--out", str(tmp_path / "out"))
    assert code != 0 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "gen.yaml" in err and "--sequences" in err
    assert not (tmp_path / "out").exists()


def test_a_file_that_is_not_a_mapping_is_a_one_line_error(capsys, tmp_path):
    config = write(tmp_path / "gen.yaml", "- sequences\n")
    code, _, err = run(capsys, "sim", "generate", "--config", config, "--out", str(tmp_path / "out"))
    assert code != 0 and len(err.strip().splitlines()) == 1 and "mapping" in err


def test_sim_generate_writes_its_effective_config_which_config_reads_back(capsys, tmp_path):
    config = write(tmp_path / "gen.yaml", "sequences: 1\nduration: 1\nfps: 4\nenv: [office]\n")
    first = tmp_path / "first"
    code, _, err = run(capsys, "sim", "generate", "--config", config, "--out", str(first), "--seed", "7")
    assert code == 0, err
    effective = yaml.safe_load((first / "config.yaml").read_text(encoding="utf-8"))
    assert effective["sequences"] == 1 and effective["fps"] == 4.0 and effective["env"] == ["office"]
    assert effective["seed"] == 7 and effective["out"] == str(first)  # the command line's, and every default
    assert "led-mode" in effective and "config" not in effective
    again = tmp_path / "again"
    code, _, err = run(capsys, "sim", "generate", "--config", str(first / "config.yaml"), "--out", str(again))
    assert code == 0, err
    reread = yaml.safe_load((again / "config.yaml").read_text(encoding="utf-8"))
    assert reread == {**effective, "out": str(again)}  # the same run again, into the new --out


def test_help_after_config_shows_the_files_values_as_defaults(capsys, tmp_path):
    config = write(tmp_path / "gen.yaml", "sequences: 37\n")
    code, out, _ = run(capsys, "sim", "generate", "--config", config, "--help")
    assert code == 0 and "[default: 37]" in out


def test_a_word_yaml_reads_as_a_boolean_is_a_one_line_error_saying_to_quote_it(capsys, tmp_path):
    config = write(tmp_path / "gen.yaml", "led-mode: on\n")  # YAML 1.1: true
    code, _, err = run(capsys, "sim", "generate", "--config", config, "--out", str(tmp_path / "out"))
    assert code != 0 and len(err.strip().splitlines()) == 1
    assert "led-mode: YAML reads this as true, not text; quote it" in err
