"""Shell completion of option values (`cfkit --install-completion`): rooms, strategies and URI schemes.

Typer calls these only while completing (`_CFKIT_COMPLETE=...`), so each may import the library then; building
the commands for `cfkit --help` imports none of it. Names the library writes as literals are read from source
(`library_constant`), the rooms from `cfkit.sim.environments` itself (they are code).
"""

from __future__ import annotations

from cfkit.cli.defaults import library_constant

# The cflib link drivers a drone URI may name: the Crazyradio, CrazySim's UDP, the USB cable, a UART and the
# in-process simulator (`cfkit.sim.cflib_driver`).
DRONE_SCHEMES = ("radio://", "udp://", "usb://", "serial://", "simlink://")


def _starting(candidates: list[str] | tuple[str, ...], incomplete: str) -> list[str]:
    return [c for c in candidates if c.startswith(incomplete)]


def environments(incomplete: str) -> list[str]:
    """The simulated rooms (`cfkit sim envs`) that start with `incomplete`."""
    from cfkit.sim.environments import environment_names

    return _starting(environment_names(), incomplete)


def strategies(incomplete: str) -> list[str]:
    """The training strategies (`cfkit.learn.config.STRATEGIES`) that start with `incomplete`."""
    return _starting(library_constant("cfkit.learn.config:STRATEGIES"), incomplete)


def drone_uris(incomplete: str) -> list[str]:
    """The drone URI schemes that start with `incomplete`."""
    return _starting(DRONE_SCHEMES, incomplete)


def camera_uris(incomplete: str) -> list[str]:
    """The camera URI schemes (`cfkit.io.uris.CAMERA_ADAPTERS`) that start with `incomplete`."""
    return _starting([f"{s}://" for s in library_constant("cfkit.io.uris:CAMERA_ADAPTERS")], incomplete)


def mocap_uris(incomplete: str) -> list[str]:
    """The motion-capture URI schemes (`cfkit.io.uris.MOCAP_ADAPTERS`; `mock` is a bare word) that start with
    `incomplete`."""
    schemes = library_constant("cfkit.io.uris:MOCAP_ADAPTERS")
    return _starting([s if s == "mock" else f"{s}://" for s in schemes], incomplete)
