"""One table from URI scheme to port adapter, for `--camera` and `--mocap`.

`open_camera(uri)` and `open_mocap(spec)` return adapters that are not opened yet (constructors touch nothing);
call `open()` or use them as context managers. Adapters are imported when chosen, so parsing a command line
imports no backend.

    --camera tcp://HOST[:PORT]                     CpxCamera (AI-deck WiFi streamer, real or simulated)
    --mocap  vicon://HOST | optitrack://HOST | qualisys://HOST[:PORT] | vrpn://HOST[:PORT]
                                                   MotionCaptureMocap (the motioncapture library)
    --mocap  mock | mock:NAME(x,y,z,qw,qx,qy,qz);...  MotionCaptureMocap, the library's static mock
    --mocap  sim://HOST:PORT                       SimMocap (the simulator's local stream)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from cfkit.errors import ConfigError

if TYPE_CHECKING:
    from cfkit.io.ports import Camera, Mocap

# scheme -> (module, class). The "mock" entry also matches the bare word `mock`.
CAMERA_ADAPTERS = {"tcp": ("cfkit.io.camera", "CpxCamera")}
MOCAP_ADAPTERS = {
    "vicon": ("cfkit.io.mocap", "MotionCaptureMocap"),
    "optitrack": ("cfkit.io.mocap", "MotionCaptureMocap"),
    "qualisys": ("cfkit.io.mocap", "MotionCaptureMocap"),
    "vrpn": ("cfkit.io.mocap", "MotionCaptureMocap"),
    "mock": ("cfkit.io.mocap", "MotionCaptureMocap"),
    "sim": ("cfkit.io.mocap_stream", "SimMocap"),
}
CAMERA_FORMS = "tcp://HOST[:PORT]"
MOCAP_FORMS = ("vicon://HOST, optitrack://HOST, qualisys://HOST[:PORT], vrpn://HOST[:PORT], mock, "
               "mock:NAME(x,y,z,qw,qx,qy,qz);..., sim://HOST:PORT")


def _scheme(uri: str) -> str:
    if uri == "mock" or uri.startswith("mock:"):
        return "mock"
    scheme, sep, _ = uri.partition("://")
    return scheme if sep else ""


def _adapter(table: dict[str, tuple[str, str]], uri: str, what: str, forms: str):
    if not isinstance(uri, str) or not uri.strip():
        raise ConfigError(f"{what} URI is empty; expected one of: {forms}")
    scheme = _scheme(uri.strip())
    if scheme not in table:
        raise ConfigError(f"{what} URI {uri!r} has no known scheme; expected one of: {forms}")
    module, name = table[scheme]
    return getattr(importlib.import_module(module), name)(uri.strip())


def open_camera(uri: str) -> Camera:
    """The camera adapter for `uri` (not opened).

    Raises:
        ConfigError: an unknown scheme or a malformed URI (the message lists the accepted forms).
    """
    return _adapter(CAMERA_ADAPTERS, uri, "camera", CAMERA_FORMS)


def open_mocap(spec: str) -> Mocap:
    """The motion-capture adapter for `spec` (not opened).

    Raises:
        ConfigError: an unknown scheme or a malformed spec (the message lists the accepted forms).
    """
    return _adapter(MOCAP_ADAPTERS, spec, "mocap", MOCAP_FORMS)
