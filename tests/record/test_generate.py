import cv2
import pytest

from cfkit.cli import main
from cfkit.io.recording_reader import open_recording
from cfkit.record.generate import GenerateConfig, generate


def masked_bytes(path):
    """File bytes with the wall-clock `created_utc` value blanked (the only thing allowed to differ)."""
    data = path.read_bytes()
    created = open_recording(path).metadata()["cfkit.sequence"]["created_utc"].encode()
    assert data.count(created) == 1
    return data.replace(created, b"X" * len(created))


def test_same_seed_same_files_byte_for_byte(tmp_path):
    config = dict(sequences=2, duration_s=2.0, fps=10.0, seed=11)
    a = generate(GenerateConfig(out=tmp_path / "a", **config))
    b = generate(GenerateConfig(out=tmp_path / "b", **config))
    c = generate(GenerateConfig(out=tmp_path / "c", **{**config, "seed": 12}))
    for ra, rb, rc in zip(a, b, c, strict=True):
        assert masked_bytes(ra.path) == masked_bytes(rb.path)
        assert masked_bytes(ra.path) != masked_bytes(rc.path)
    assert [r.environment for r in a] == ["mocap-lab", "office"]  # rooms rotate


def test_parallel_workers_write_the_same_files(tmp_path):
    config = dict(sequences=2, duration_s=1.0, fps=5.0, seed=2)
    serial = generate(GenerateConfig(out=tmp_path / "serial", **config))
    parallel = generate(GenerateConfig(out=tmp_path / "parallel", workers=2, **config))
    for s, p in zip(serial, parallel, strict=True):
        assert masked_bytes(s.path) == masked_bytes(p.path)


def run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_generate_info_recover(capsys, tmp_path):
    out = tmp_path / "rec"
    code, stdout, _ = run(capsys, "sim", "generate", "--out", str(out), "--sequences", "1", "--duration", "2",
                          "--fps", "5", "--env", "office", "--led-mode", "independent", "--led-interval", "0.5,1",
                          "--distance-range", "0.4,0.9")
    assert code == 0 and "wrote 1 recording, coverage PNGs and config.yaml to" in stdout
    path = out / "seq-0000.mcap"
    assert cv2.imread(str(out / "seq-0000.coverage.png")) is not None
    code, stdout, _ = run(capsys, "info", str(path))
    assert code == 0 and "closed cleanly" in stdout and "/observer/camera/image" in stdout
    assert "independent" in stdout and "office" in stdout
    assert "telemetry: none recorded" in stdout  # no links in a simulated sequence
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    code, stdout, _ = run(capsys, "info", str(cut))
    assert code == 0 and "cut off" in stdout
    code, stdout, _ = run(capsys, "recover", str(cut), str(tmp_path / "fixed.mcap"))
    assert code == 0 and "messages saved" in stdout and "cut off" in stdout
    assert open_recording(tmp_path / "fixed.mcap").clean


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["info", "{tmp}/nothing.mcap"], "no such file"),
        (["info", "{tmp}/text.mcap"], "not an MCAP file"),
        (["info", "{tmp}/empty.mcap"], "empty file"),
        (["sim", "generate", "--out", "{tmp}/existing"], "already exists"),
        (["sim", "generate", "--out", "/proc/cfkit-cannot-write-here"], "cannot write"),
        (["sim", "generate", "--out", "{tmp}/x", "--env", "moon"], "unknown environment"),
        (["sim", "generate", "--out", "{tmp}/x", "--led-mode", "disco"], "unknown LED mode"),
        (["sim", "generate", "--out", "{tmp}/x", "--sequences", "0"], "at least 1"),
        (["sim", "generate", "--out", "{tmp}/x", "--led-interval", "2"], "MIN,MAX"),
        (["sim", "generate", "--out", "{tmp}/x", "--distance-range", "1,0.5"], "bad distance range"),
        (["recover", "{tmp}/text.mcap", "{tmp}/out.mcap"], "not an MCAP file"),
    ],
)
def test_bad_input_one_line_error_and_nothing_overwritten(capsys, tmp_path, args, message):
    (tmp_path / "text.mcap").write_text("not a recording")
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "existing").mkdir()
    (tmp_path / "existing" / "seq-0000.mcap").write_bytes(b"precious")
    code, _, err = run(capsys, *[a.format(tmp=tmp_path) for a in args])
    assert code != 0
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert (tmp_path / "existing" / "seq-0000.mcap").read_bytes() == b"precious"
