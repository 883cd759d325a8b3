"""`cfkit sim serve`: the command in a subprocess (stock cflib, the camera and the motion capture against it, a
whole `cfkit record` at 10 % datagram loss) and the library in this process (the in-process cflib driver)."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import threading
from contextlib import contextmanager

import numpy as np
import pytest

from cfkit.cli import main
from cfkit.errors import ConfigError
from cfkit.io.camera import CpxCamera
from cfkit.io.mocap_stream import SimMocap
from cfkit.io.recording_reader import open_recording, recording_info
from cfkit.sim.serve import ServeConfig, serve
from tests.sim.helpers import CFKIT, init_cflib, run_with_deadline, stock_cflib_flight, wait_until


@contextmanager
def served(*options: str):
    """`cfkit sim serve` in a subprocess on free ports; yields `(process, endpoints, lines)` once it is ready."""
    proc = subprocess.Popen([*CFKIT, "sim", "serve", "--base-port", "0", "--camera-port", "0", "--mocap-port", "0",
                             "--seconds", "120", *options], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line.strip()) for line in proc.stdout], daemon=True).start()
    try:
        endpoints = {}
        while (line := lines.get(timeout=60)) != "ready":
            name, _, uri = line.partition(" ")
            if not name.startswith("#"):
                endpoints[name] = uri
        yield proc, endpoints, lines
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)


def test_stock_cflib_camera_and_mocap_against_the_command_which_stops_on_sigterm(tmp_path):
    with served("--env", "office", "--fps", "20") as (proc, endpoints, lines):
        assert set(endpoints) == {"observer", "target", "camera", "mocap"}
        assert endpoints["observer"].startswith("udp://127.0.0.1:") and endpoints["camera"].startswith("tcp://")
        figures = run_with_deadline(lambda: stock_cflib_flight(endpoints["target"], str(tmp_path)), 30)
        assert abs(figures["hover_z"] - 0.5) < 0.03
        with CpxCamera(endpoints["camera"]) as camera:
            frame = camera.read(5.0)
            assert frame.image.shape == (320, 320) and frame.image.std() > 5  # a rendered room, not a blank
        with SimMocap(endpoints["mocap"]) as mocap:
            bodies = mocap.read(2.0).bodies
            assert set(bodies) == {"observer", "target"} and mocap.info["environment"] == "office"
            assert bodies["target"].position[2] < 0.05  # landed again
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
        rest = []
        while not lines.empty():
            rest.append(lines.get())
        assert rest[-1] == "stopped"


def test_cfkit_record_against_the_command_at_ten_percent_loss_and_camera_drops_completes(tmp_path, capsys):
    from cfkit.viz import entities as E
    from tests.viz.rrd import Rrd

    out, live = tmp_path / "flight.mcap", tmp_path / "live.rrd"
    with served("--env", "office", "--fps", "15", "--loss", "0.1", "--seed", "3",
                "--camera-drop-every", "2.5") as (_, endpoints, _lines):
        code = main(["record", "--target", endpoints["target"], "--observer", endpoints["observer"],
                     "--camera", endpoints["camera"], "--mocap", endpoints["mocap"], "--out", str(out),
                     "--duration", "3", "--led-mode", "independent", "--seed", "17",  # a short approach
                     "--rerun", str(live)])
        stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    assert f"wrote {out}" in stdout and f"wrote {live}" in stdout
    # The live viewer saw the flight as it was recorded (frames rate-limited to 10 Hz, poses to 30 Hz).
    rrd = Rrd(live)
    assert rrd.rows(E.IMAGE) > 3 * 5 and rrd.rows(E.body("target")) > 3 * 10 and rrd.rows(E.LED_COMMAND) >= 1
    recording = open_recording(out)
    assert recording.clean
    flight = recording.metadata()["cfkit.flight"]
    assert flight["reason"] == "completed" and flight["landed_target"] == flight["landed_observer"] == "true"
    assert int(flight["frames"]) > 3 * 15
    # The camera connection was cut mid-frame every 2.5 s: the client reconnected, and the lost frames are gaps in
    # the frame ids, counted as dropped.
    ids = np.array([m.sequence for m in recording.messages("/observer/camera/image")])
    gaps = int(np.sum(np.diff(ids) - 1))
    assert np.all(np.diff(ids) >= 1) and 1 <= gaps <= int(flight["dropped_frames"])
    assert recording.metadata()["cfkit.sequence"]["led_mode"] == "independent"
    # The loss is in the file: each drone's telemetry counts the link pings it lost.
    telemetry = recording_info(out).telemetry
    for role in ("target", "observer"):
        t = telemetry[role]
        assert t.samples > 50 and t.pings_lost > 0 and t.quality_min < 100 and t.supervisor_states


def test_the_in_process_driver_reaches_the_same_drones(tmp_path):
    # Stock cflib flying through simlink:// is test_cflib_driver's; the target's LEDs over it, the test below.
    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env="office", namespace="serve-test")) as sim:
        assert sim.simlink == {"observer": "simlink://serve-test-observer", "target": "simlink://serve-test-target"}
        observer = sim.firmware["observer"]
        # The observer's camera exposure is a parameter: written over CRTP, it changes the rendered frames.
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

        init_cflib()
        with SyncCrazyflie(sim.simlink["observer"], cf=Crazyflie(rw_cache=str(tmp_path))) as scf:
            scf.wait_for_params()
            scf.cf.param.set_value("camera.exposure", 0)
            assert wait_until(lambda: sim.world.exposure == 0, 2.0)
        assert observer.param("camera.exposure") == 0


def test_bad_options_and_taken_ports_are_one_line_errors():
    with pytest.raises(ConfigError, match="--drones"):
        ServeConfig(drones=3)
    with pytest.raises(ConfigError, match="unknown exposure"):
        ServeConfig(exposure="blinding")
    with pytest.raises(ConfigError, match="--fps"):
        ServeConfig(fps=500)
    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, inprocess=False)) as sim:
        taken = int(sim.camera.rsplit(":", 1)[1])
        with pytest.raises(ConfigError, match=f"cannot serve the simulated camera on 127.0.0.1:{taken}"), \
                serve(ServeConfig(base_port=0, camera_port=taken, mocap_port=0, inprocess=False)):
            pass


def test_the_camera_shows_the_leds_the_target_was_told_to_show(tmp_path):
    import time

    from cfkit.io.crazyflie import CflibLink
    from cfkit.leds import ALL_OFF, ALL_ON

    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env="office", fps=30, namespace="leds")) as sim:
        with sim.runtime.lock:
            truth = sim.world.ground_truth()  # both on the floor, facing each other: the target is in view
        assert truth.visible
        u, v = round(truth.u), round(truth.v)
        brightest = {}
        with CflibLink(sim.simlink["target"], cache_dir=tmp_path) as target, CpxCamera(sim.camera) as camera:
            for bitmask in (ALL_OFF, ALL_ON):
                target.set_led_bitmask(bitmask)  # over CRTP; the echo means the firmware has it
                written_ns = time.time_ns()
                while (frame := camera.read(2.0)).capture_time_ns < written_ns + 40_000_000:
                    pass  # frames rendered before the change
                brightest[bitmask] = int(frame.image[v - 12:v + 12, u - 12:u + 12].max())
    assert brightest[ALL_ON] == 255 and brightest[ALL_OFF] < 200
