"""`cfkit record` as a user runs it: a subprocess flying the simulator (in this process, so the test sees the world)."""

from __future__ import annotations

from cfkit.cli import main
from cfkit.io.recording_reader import open_recording
from tests.record.helpers import down, interrupt_cli, landed, simulator

ROLES = ("target", "observer")


def command(sim, out, *options):
    return ["record", "--target", sim.crazyflies["target"], "--observer", sim.crazyflies["observer"],
            "--camera", sim.camera, "--mocap", sim.mocap, "--out", str(out), *options]


def airborne(sim) -> bool:
    with sim.runtime.lock:
        return all(getattr(sim.world, role).state.position[2] > 0.3 for role in ROLES)


def test_ctrl_c_lands_both_drones_and_leaves_a_valid_file(tmp_path):
    out = tmp_path / "flight.mcap"
    with simulator(inprocess=False) as sim:
        returncode, stdout, stderr = interrupt_cli(command(sim, out, "--duration", "30"), lambda: airborne(sim),
                                                   60.0)
        assert returncode == 130, stderr
        assert "cfkit: error: interrupted" in stderr and "landed: target, observer" in stderr
        assert "Traceback" not in stderr
        assert all(landed(sim, role) for role in ROLES)  # on the floor, motors off: landed, not dropped
    assert f"wrote {out}" in stdout
    recording = open_recording(out)
    assert recording.clean
    flight = recording.metadata()["cfkit.flight"]
    assert flight["reason"] == "interrupted" and flight["landed_target"] == flight["landed_observer"] == "true"


def test_a_link_that_does_not_answer_is_named_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "flight.mcap"
    with simulator(inprocess=False) as sim:
        sim.service.servers["observer"].stop()  # the observer is switched off
        code = main(command(sim, out, "--connect-timeout", "1"))
        _, stderr = capsys.readouterr()
        assert all(down(sim, role) for role in ROLES)
    assert code == 2  # a drone that is off or refuses the connection is the user's to fix (cfkit/errors.py)
    line = stderr.strip().splitlines()[-1]
    assert line.startswith("cfkit: error: observer Crazyflie at udp://127.0.0.1:") and "connection refused" in line
    assert not out.exists()


def test_a_config_file_flies_and_the_recording_keeps_the_effective_options(tmp_path, capsys):
    import json

    out = tmp_path / "flight.mcap"
    config = tmp_path / "record.yaml"
    config.write_text("duration: 1\nled-mode: 'on'\nseed: 4\n", encoding="utf-8")
    with simulator(inprocess=False) as sim:
        code = main([*command(sim, out), "--config", str(config), "--seed", "5"])
        _, stderr = capsys.readouterr()
    assert code == 0, stderr
    recording = open_recording(out)
    options = {key: json.loads(value) for key, value in recording.metadata()["cfkit.config"].items()}
    assert options["duration"] == 1.0 and options["led-mode"] == "on"  # the file's
    assert options["seed"] == 5 and options["out"] == str(out)  # the command line's, over the file
    assert recording.metadata()["cfkit.sequence"]["seed"] == "5"
