"""`cfkit track-report` on crafted recordings whose figures are known."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from cfkit.cli import main
from cfkit.errors import InputError
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from cfkit.io import recording as rec
from cfkit.io.recording import RecordingWriter, SequenceMetadata
from cfkit.track.report import load_run, plot_title, track_report
from cfkit.track.servo import Mode, SetpointKind
from cfkit.track.tracker import Outcome, Status

T0 = 1_800_000_000_000_000_000


def craft(path, errors_y, errors_z, latencies_s=(), confidences=(), network="float", settle_samples=3,
          model="runs/led-p-30", outcomes=()):
    """A fly-track-like recording: `settle_samples` error samples before the trajectory (negative trajectory
    time, excluded from the figures), then one per given error, 20 Hz; servo messages (one per latency, then one
    per tracker outcome, None for a timer update) and prediction messages."""
    meta = SequenceMetadata("crafted", "normal", "on", 0, True, CameraCalibration.aideck(), camera_extrinsics())
    with RecordingWriter(path, meta, fsync=False) as writer:
        writer.add_metadata("cfkit.track", {"trajectory": "sweep", "mode": "ground", "network": network,
                                            "model": model, "min_confidence": "0.2"})
        samples = [(0.5, 0.5)] * settle_samples + list(zip(errors_y, errors_z, strict=True))
        for i, (dy, dz) in enumerate(samples):
            t = (i - settle_samples) * 0.05
            stamp = T0 + i * 50_000_000
            ideal = np.array([0.0, 0.2 * np.sin(t), 1.0])
            observer = ideal + np.array([0.0, dy, dz])
            target = ideal + np.array([1.0, 0.0, 0.0])
            writer.write(rec.TOPIC_TRACKING_ERROR, rec.tracking_error_message(
                stamp, t, target, observer, ideal, observer[1:], ideal[1:], 0.0), stamp, stamp)
        for i, latency in enumerate(latencies_s):
            stamp = T0 + i * 50_000_000
            writer.write(rec.TOPIC_SERVO, rec.servo_message(int(Mode.TRACK), int(SetpointKind.VELOCITY), stamp,
                                                            latency_s=latency), stamp, stamp)
        for i, outcome in enumerate(outcomes):
            stamp = T0 + i * 50_000_000
            writer.write(rec.TOPIC_SERVO, rec.servo_message(int(Mode.TRACK), int(SetpointKind.VELOCITY), stamp,
                                                            track_status=Status.CONFIRMED, track_outcome=outcome,
                                                            track_point=(160.0, 150.0)), stamp, stamp)
        for i, confidence in enumerate(confidences):
            stamp = T0 + i * 50_000_000
            writer.write(rec.TOPIC_PREDICTION, rec.prediction_message(i, 160, 160, confidence, 0.5, network, 0.01,
                                                                      stamp), stamp, stamp)
        writer.add_metadata("cfkit.flight", {"reason": "completed"})
    return path


def test_figures_are_the_mean_and_std_of_the_error_on_the_plane_over_the_trajectory(tmp_path):
    path = craft(tmp_path / "a.mcap", [0.03, 0.0, -0.03, 0.0], [0.04, 0.05, 0.04, -0.05],
                 latencies_s=[0.010, 0.020, 0.030, 0.0], confidences=[0.1, 0.3, 0.5])
    s = load_run(path).summary()
    errors = np.array([0.05, 0.05, 0.05, 0.05])  # |(0.03, 0.04)| = 0.05 ...; the settling samples are left out
    assert s["samples"] == 4 and s["error_mean_m"] == pytest.approx(errors.mean())
    assert s["error_std_m"] == pytest.approx(0.0, abs=1e-12)
    assert s["tracked_s"] == pytest.approx(0.15)
    # Timer updates (latency 0) are not frames: three latencies.
    assert s["latency_count"] == 3 and s["latency_median_ms"] == pytest.approx(20.0)
    assert (s["predictions"], s["confident"]) == (3, 2)  # at least min_confidence = 0.2
    uneven = load_run(craft(tmp_path / "b.mcap", [0.1, 0.0, 0.0], [0.0, 0.0, 0.02])).summary()
    assert uneven["error_mean_m"] == pytest.approx(0.04) and uneven["error_std_m"] == pytest.approx(
        np.std([0.1, 0.0, 0.02]))


def test_the_trackers_outcomes_are_counted_and_printed(tmp_path, capsys):
    outcomes = [Outcome.ACQUIRING] * 3 + [Outcome.ACCEPTED] * 5 + [None, Outcome.COASTED, Outcome.REJECTED] * 2
    run = load_run(craft(tmp_path / "kalman.mcap", [0.03] * 3, [0.04] * 3, outcomes=outcomes))
    assert run.track_outcomes == {"idle": 0, "acquiring": 3, "accepted": 5, "coasted": 2, "rejected": 2, "dropped": 0}
    assert run.summary()["track_rejected"] == 2
    assert main(["track-report", str(run.path), "--plot", str(tmp_path / "k.png")]) == 0
    assert "; tracker: 3 acquiring, 5 accepted, 2 coasted, 2 rejected; completed" in capsys.readouterr().out
    plain = load_run(craft(tmp_path / "none.mcap", [0.03] * 3, [0.04] * 3, latencies_s=[0.01]))
    assert plain.track_outcomes == {} and "track_accepted" not in plain.summary()


def test_cli_prints_each_run_a_comparison_table_a_plot_and_json(tmp_path, capsys):
    a = craft(tmp_path / "led-p-30.mcap", [0.03] * 5, [0.04] * 5, network="led-p")
    b = craft(tmp_path / "bas-30.mcap", [0.12] * 5, [0.0] * 5, network="bas")
    plot, figures = tmp_path / "fig7.png", tmp_path / "figures.json"
    assert main(["track-report", str(a), str(b), "--plot", str(plot), "--json", str(figures)]) == 0
    out = capsys.readouterr().out
    assert "led-p-30: sweep, ground (led-p)" in out and "mean 5.0 cm, std 0.0 cm" in out
    assert "bas-30: sweep" in out and "mean 12.0 cm" in out
    rows = [line for line in out.splitlines() if line.startswith("| ")]
    assert len(rows) == 3 and "error mean (cm)" in rows[0]
    assert "| 5.0 " in rows[1] and "| 12.0 " in rows[2]
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[0] > 300 and image.std() > 10  # a drawn figure, not a blank one
    written = json.loads(figures.read_text())
    assert [r["run"] for r in written] == ["led-p-30", "bas-30"]
    assert written[1]["error_mean_m"] == pytest.approx(0.12) and written[0]["latency_median_ms"] is None


def test_the_plot_title_names_a_run_once_when_its_name_is_its_mode_or_model(tmp_path):
    # The demo's tracking flight: ground.mcap, flown by runs/ub in ground mode.
    ground = load_run(craft(tmp_path / "ground.mcap", [0.03] * 3, [0.04] * 3, model="runs/ub"))
    assert plot_title([ground]).splitlines()[1] == "ground (ub, float): error mean 5.0 cm, std 0.0 cm"
    named = load_run(craft(tmp_path / "ub.mcap", [0.03] * 3, [0.04] * 3, model="runs/ub", network="ub"))
    assert named.label == "ub (ground)"
    plain = load_run(craft(tmp_path / "first.mcap", [0.03] * 3, [0.04] * 3))
    assert plain.label == "first (led-p-30, float, ground)"


def test_a_recording_that_is_not_a_tracking_flight_is_named(tmp_path, capsys):
    path = tmp_path / "record.mcap"
    meta = SequenceMetadata("plain", "normal", "on", 0, True, CameraCalibration.aideck(), camera_extrinsics())
    with RecordingWriter(path, meta, fsync=False) as writer:
        writer.write(rec.TOPIC_LED, rec.led_message(15, T0), T0, T0)
    with pytest.raises(InputError, match="not a cfkit fly-track recording"):
        track_report([path])
    assert main(["track-report", str(path)]) == 2
    err = capsys.readouterr().err
    assert "record.mcap" in err and "not a cfkit fly-track recording" in err and "Traceback" not in err
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    assert main(["track-report", str(tmp_path / "junk.mcap")]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_outputs_are_never_overwritten_without_force_and_the_written_path_is_printed(tmp_path, capsys):
    path = craft(tmp_path / "a.mcap", [0.03] * 3, [0.04] * 3)
    plot, figures = tmp_path / "fig.png", tmp_path / "figures.json"
    plot.write_bytes(b"my figure")
    figures.write_text("my figures")
    (tmp_path / "existing").mkdir()
    for args, message in [
        (["--plot", plot], "fig.png already exists (pass --force to overwrite)"),
        (["--plot", tmp_path / "new.png", "--json", figures], "figures.json already exists"),
        (["--plot", tmp_path / "x.txt"], "x.txt: expected a file ending in .png"),  # was matplotlib's ValueError
        (["--plot", tmp_path / "existing"], "existing: expected a file ending in .png"),  # was written as .png
        (["--plot", tmp_path / "no" / "dir.png"], "directory"),
        (["--json", tmp_path / "figures.txt"], "expected a file ending in .json"),
    ]:
        assert main(["track-report", str(path), *map(str, args)]) == 2, args
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and message in err, (args, err)
    assert plot.read_bytes() == b"my figure" and figures.read_text() == "my figures"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "existing", "fig.png", "figures.json"]
    assert main(["track-report", str(path), "--plot", str(plot), "--json", str(figures), "--force"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote {plot} and {figures}"
    assert cv2.imread(str(plot)) is not None and json.loads(figures.read_text())[0]["run"] == "a"
    assert main(["track-report", str(path)]) == 0  # the default figure, beside the recording
    assert capsys.readouterr().out.splitlines()[-1] == f"wrote {tmp_path / 'a.track.png'}"
    assert main(["track-report", str(path)]) == 2
    assert "a.track.png already exists" in capsys.readouterr().err
