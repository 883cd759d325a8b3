"""Shell completion: `cfkit --install-completion`, and the values completed (rooms, strategies, URI schemes)."""

from __future__ import annotations

import os
import subprocess
import sys

from cfkit.cli import completion
from cfkit.io.uris import CAMERA_ADAPTERS, MOCAP_ADAPTERS
from cfkit.learn.config import STRATEGIES
from cfkit.sim.environments import environment_names


def test_rooms_and_strategies_complete_from_the_librarys_names():
    assert completion.environments("") == environment_names()
    assert completion.environments("off") == ["office"]
    assert completion.strategies("") == list(STRATEGIES)
    assert completion.strategies("bas-") == ["bas-tl", "bas-tl-steps"]
    assert completion.strategies("x") == []


def test_uris_complete_to_their_schemes():
    assert completion.drone_uris("") == ["radio://", "udp://", "usb://", "serial://", "simlink://"]
    assert completion.drone_uris("s") == ["serial://", "simlink://"]
    assert completion.camera_uris("") == [f"{scheme}://" for scheme in CAMERA_ADAPTERS]
    assert completion.mocap_uris("") == [s if s == "mock" else f"{s}://" for s in MOCAP_ADAPTERS]
    assert completion.mocap_uris("v") == ["vicon://", "vrpn://"]


def complete(*words: str) -> list[str]:
    """What bash completion offers for the command line `words` (the last one incomplete), through Typer's
    completion protocol as the installed script calls it."""
    env = {**os.environ, "_CFKIT_COMPLETE": "complete_bash", "COMP_WORDS": " ".join(["cfkit", *words]),
           "COMP_CWORD": str(len(words))}
    result = subprocess.run([sys.executable, "-c", "from cfkit.cli import main; main()"], env=env,
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    return result.stdout.split()


def test_bash_completes_a_room_and_a_strategy_end_to_end():
    assert complete("sim", "generate", "--env", "wa") == ["warehouse"]
    assert complete("train", "data", "--strategy", "l") == ["ledp"]
    assert "--config" in complete("train", "--con")


def test_the_root_command_offers_to_install_completion(capsys):
    from cfkit.cli import main

    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "--install-completion" in out and "--show-completion" in out
