"""Calls into the sanitized C servo core, run in a child process (numpy and ctypes only, no torch)."""

from __future__ import annotations

from cfkit.deploy import ccore


def run_scenario(library: str, scenario: dict, with_track: bool = False) -> list[dict]:
    """The C core's setpoint after every update op of a test-vector scenario (`with_track`: and under "track"
    `cfk_servo_track_state`)."""
    core = ccore.ServoCore(library, scenario["params"])
    out = []
    for op in scenario["ops"]:
        if op["op"] == "engage":
            core.engage(op["state"])
        elif op["op"] == "disengage":
            core.disengage()
        else:
            out.append(core.update(op["state"], op.get("prediction")))
            if with_track:
                out[-1]["track"] = core.track_state()
    return out


def default_params(library: str) -> dict:
    return ccore.ServoCore.default_params(library)


def run_ops(library: str, params: dict, ops: list[tuple[str, dict, dict | None]]) -> list[dict]:
    core = ccore.ServoCore(library, params)
    out = []
    for op, state, prediction in ops:
        if op == "engage":
            core.engage(state)
        else:
            out.append(core.update(state, prediction))
    return out


def run_track_scenario(library: str, scenario: dict) -> list[dict]:
    """The C tracker's outcome and state after every frame of a test-vector scenario."""
    core = ccore.TrackCore(library, scenario["params"])
    out = []
    for f in scenario["frames"]:
        outcome = core.step(f["time_ms"], f["u"], f["v"], f["confident"])
        out.append({"outcome": outcome, **core.state()})
    return out


def track_default_params(library: str) -> dict:
    return ccore.TrackCore.default_params(library)
