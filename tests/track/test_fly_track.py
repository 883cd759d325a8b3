"""`fly_track()` closing the loop on the simulator in real time: the ground loop (frames over CPX -> the trained
network -> the servo -> setpoints over cflib), the onboard path (the simulated observer runs the int8 network
and the C servo core; the host only sets parameters and reads logs), landing on Ctrl-C. The network is a small
one trained on the simulator (`tracking_run`); nothing is mocked. Hovering when detections stop and landing on
a lost target are the drivers' logic, tested on fakes in test_observer_drivers.py."""

from __future__ import annotations

import numpy as np

from cfkit.errors import InputError
from cfkit.flight.safety import COMPLETED
from cfkit.io import recording as rec
from cfkit.io.recording_reader import open_recording
from cfkit.track.config import TrackConfig
from cfkit.track.fly_track import fly_track
from cfkit.track.report import load_run
from cfkit.track.servo import Mode
from tests.record.helpers import interrupt_cli, landed, simulator

ROLES = ("target", "observer")


def track_config(sim, out, run, **changes) -> TrackConfig:
    """A short slow sweep with brisk moves to the start (the tests' bound)."""
    settings = {"target": sim.simlink["target"], "observer": sim.simlink["observer"], "camera": sim.camera,
                "mocap": sim.mocap, "out": out, "model": run, "trajectory": "sweep", "duration_s": 8.0,
                "period_s": 12.0, "amplitude_y_m": 0.25, "amplitude_z_m": 0.15, "connect_timeout_s": 5.0,
                "takeoff_speed_m_s": 1.0, "approach_speed_m_s": 1.0, "land_speed_m_s": 0.8, "fsync": False,
                **changes}
    return TrackConfig(**settings)


def watch_view(sim):
    """An `on_status` callback that notes, a few times a second while the target flies its trajectory, whether
    the simulated world has the target in the observer's camera view (and how far off centre)."""
    seen = []

    def on_status(status) -> None:
        if status.phase == "tracking":
            with sim.runtime.lock:
                truth = sim.world.ground_truth()
            seen.append((truth.visible, float(np.hypot(truth.u - 160.0, truth.v - 160.0))))

    on_status.seen = seen
    return on_status


def test_the_ground_loop_keeps_the_target_in_view_on_a_slow_sweep(tracking_run, tmp_path):
    from cfkit.viz import entities as E
    from cfkit.viz.live import LiveViewer
    from tests.viz.rrd import Rrd

    out = tmp_path / "ground.mcap"
    viewer = LiveViewer.open(save=tmp_path / "live.rrd")  # what --rerun FILE.rrd does
    with simulator(env="mocap-lab") as sim:
        view = watch_view(sim)
        try:
            result = fly_track(track_config(sim, out, tracking_run), on_status=view, listener=viewer)
        finally:
            viewer.close()
        assert all(landed(sim, role) for role in ROLES)
    live = Rrd(tmp_path / "live.rrd")  # the live view: frames with their predictions, the error on the plane
    assert live.rows(E.IMAGE) > 20 and live.rows(E.PREDICTION) > 20 and live.rows("/scalars/track/error_m") > 50
    assert len(view.seen) > 10 and all(visible for visible, _ in view.seen)
    assert np.median([off_centre for _, off_centre in view.seen]) < 60.0  # px of 320: kept in the middle
    assert result.reason == COMPLETED and result.clean and result.landed == {"target": True, "observer": True}
    assert result.error_mean_m < 0.15 and result.error_samples > 100
    assert result.servo_time_s.get("TRACK", 0.0) > 0.8 * 8.0
    # Every prediction steered at once: capture -> setpoint bounded. The 50 ms target is benchmarks/fly_track.py's
    # (6.5 ms on an AMX laptop); this test measured 68 ms on a 2-core AVX2 EPYC, where the network runs 3-8x
    # slower and shares the cores with the simulator's rendering.
    assert len(result.latencies_ms) > 40 and result.latency_ms(50) < 100.0
    recording = open_recording(out)
    servo = [m.decode() for m in recording.messages(rec.TOPIC_SERVO)]
    assert {s.source for s in servo} == {"ground"} and any(s.mode == Mode.TRACK for s in servo)
    assert sum(1 for _ in recording.messages(rec.TOPIC_PREDICTION)) == result.predictions
    # What Foxglove draws: every frame's true point (projected from the motion capture), every prediction's point.
    frames = [m.decode() for m in recording.messages(rec.TOPIC_IMAGE)]
    truths = [m.decode() for m in recording.messages(rec.TOPIC_TRUTH_ANNOTATIONS)]
    drawn = [m.decode() for m in recording.messages(rec.TOPIC_PREDICTION_ANNOTATIONS)]
    assert [t.timestamp.ToNanoseconds() for t in truths] == [f.timestamp.ToNanoseconds() for f in frames]
    assert sum(1 for t in truths if t.points) > 40 and len(drawn) == result.predictions
    meta = recording.metadata()
    assert meta["cfkit.track"]["mode"] == "ground" and meta["cfkit.track"]["trajectory"] == "sweep"
    assert meta["cfkit.flight"]["reason"] == "completed"
    report = load_run(out).summary()  # track-report reads back the figures the flight measured
    assert abs(report["error_mean_m"] - result.error_mean_m) < 1e-9


def test_onboard_the_simulated_observer_runs_the_int8_network_and_the_c_servo(tracking_run, tmp_path):
    out = tmp_path / "onboard.mcap"
    # The target over cflib's serial driver on a pseudo-terminal, the GAP8's UART sniffed on another.
    with simulator(env="mocap-lab", onboard_model=tracking_run, serial=True, gap8_uart=True) as sim:
        view = watch_view(sim)
        config = track_config(sim, out, tracking_run, mode="onboard", target=sim.serial["target"],
                              gap8_console=sim.gap8_uart)
        result = fly_track(config, on_status=view)
        assert all(landed(sim, role) for role in ROLES)
        assert len(view.seen) > 10 and all(visible for visible, _ in view.seen)
        assert sim.gap8.frames > 50  # the simulated GAP8 app ran the network on its own captures
    # The tiny integer network now and then locks onto something else for a moment: the median, not the mean.
    assert result.reason == COMPLETED and np.median(load_run(out).error_m) < 0.15
    # The simulated GAP8 runs the integer network on the host: 21 fps on a fast one, about 6 on a slow 2-core CPU.
    assert result.latencies_ms == [] and result.confident > 0.8 * result.predictions > 25
    recording = open_recording(out)
    servo = [m.decode() for m in recording.messages(rec.TOPIC_SERVO)]
    assert {s.source for s in servo} == {"onboard"} and any(s.mode == Mode.TRACK for s in servo)
    # What the GAP8 sent the STM32, read off its UART: consecutive frames, as many as the app counted.
    results = [m.decode() for m in recording.messages(rec.TOPIC_GAP8_RESULT)]
    ids = [r.frame_id for r in results]
    assert len(ids) > 25 and ids == list(range(ids[0], ids[0] + len(ids)))
    console = recording.metadata()["cfkit.console"]
    assert int(console["messages"]) == len(ids) and console["malformed_bytes"] == "0" and console["lost"] == ""


def test_ctrl_c_during_tracking_lands_both_drones_and_leaves_a_valid_file(tracking_run, tmp_path):
    out = tmp_path / "interrupted.mcap"
    with simulator(env="mocap-lab", inprocess=False) as sim:
        command = ["fly-track", "--target", sim.crazyflies["target"], "--observer", sim.crazyflies["observer"],
                   "--camera", sim.camera, "--mocap", sim.mocap, "--model", str(tracking_run), "--duration", "60",
                   "--out", str(out)]
        def tracking() -> bool:
            try:
                return any(True for _ in open_recording(out).messages(rec.TOPIC_TRACKING_ERROR))
            except InputError:  # not there yet, or its first bytes not yet written
                return False

        returncode, stdout, stderr = interrupt_cli(command, tracking, 90.0)
        assert returncode == 130, stderr
        assert "interrupted" in stderr and "landed: target, observer" in stderr and "Traceback" not in stderr
        assert all(landed(sim, role) for role in ROLES)
    assert f"wrote {out}" in stdout
    recording = open_recording(out)
    assert recording.clean and recording.metadata()["cfkit.flight"]["reason"] == "interrupted"
