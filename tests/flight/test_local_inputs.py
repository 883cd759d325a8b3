"""The flying commands check every local input before any link opens: a typo fails at once, on the ground.

The links are URIs nobody serves and the connect step is replaced by one that records the attempt, so a check
that came after connecting would show as an attempt (and a link error) instead of the input's one-line error.
"""

from __future__ import annotations

import pytest

from cfkit.cli import main
from cfkit.errors import LinkTimeout
from cfkit.flight import flight

LINKS = ["--target", "udp://127.0.0.1:9", "--observer", "udp://127.0.0.1:10", "--camera", "tcp://127.0.0.1:11",
         "--mocap", "sim://127.0.0.1:12", "--connect-timeout", "30"]

# (command, its options, what the error says), with {tmp} the test's directory.
CASES = [
    (["fly-track", "--model", "{tmp}/runs/typo"], "not a run directory (it does not exist)"),
    (["fly-track", "--model", "{tmp}"], "not a run directory: it has no config.json"),
    (["fly-track", "--model", "{tmp}", "--int8"], "model_int8.bin"),
    (["fly-track", "--model", "{tmp}", "--calibration", "{tmp}/no-such.yaml"], "cannot read calibration"),
    (["fly-track", "--mode", "onboard", "--calibration", "{tmp}/no-such.yaml"], "cannot read calibration"),
    (["record", "--calibration", "{tmp}/no-such.yaml"], "cannot read calibration"),
    (["record", "--out", "{tmp}/missing/flight.mcap"], "missing"),
]


@pytest.mark.parametrize(("options", "message"), CASES, ids=[" ".join(c[0]).replace("{tmp}", "") for c in CASES])
def test_a_bad_local_input_fails_before_any_link_opens(options, message, tmp_path, monkeypatch, capsys):
    attempts = []

    def connect(ports, config, control, opened):
        attempts.append(config.target)
        raise LinkTimeout("target Crazyflie", config.target, config.connect_timeout_s)

    monkeypatch.setattr(flight, "connect", connect)
    args = [part.format(tmp=tmp_path) for part in options]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "flight.mcap")]
    code = main([*args, *LINKS])
    err = capsys.readouterr().err
    assert attempts == [], err
    assert code == 2 and err.count("\n") == 1 and err.startswith("cfkit: error: ") and message in err, err
    assert not (tmp_path / "flight.mcap").exists()
