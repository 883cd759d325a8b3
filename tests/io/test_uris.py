
import pytest

from cfkit.errors import ConfigError
from cfkit.io.camera import CpxCamera
from cfkit.io.mocap import MotionCaptureMocap
from cfkit.io.mocap_stream import SimMocap
from cfkit.io.uris import open_camera, open_mocap


def test_camera_table():
    camera = open_camera("tcp://192.168.4.1:5000")
    assert isinstance(camera, CpxCamera) and camera.uri == "tcp://192.168.4.1:5000"
    assert (camera.host, camera.port) == ("192.168.4.1", 5000)
    assert camera._thread is None and camera._sock is None  # not opened


@pytest.mark.parametrize("spec,cls,kind", [
    ("vicon://10.0.0.5", MotionCaptureMocap, "vicon"),
    ("optitrack://10.0.0.5", MotionCaptureMocap, "optitrack"),
    ("qualisys://10.0.0.5", MotionCaptureMocap, "qualisys"),
    ("vrpn://10.0.0.5", MotionCaptureMocap, "vrpn"),
    ("mock", MotionCaptureMocap, "mock"),
    ("mock:a(0,0,1,1,0,0,0)", MotionCaptureMocap, "mock"),
    ("sim://127.0.0.1:19900", SimMocap, None),
])
def test_mocap_table(spec, cls, kind):
    mocap = open_mocap(spec)
    assert type(mocap) is cls and mocap.uri == spec
    if kind:
        assert mocap.kind == kind and mocap.pid is None  # no child process before open()
    else:
        assert mocap._sock is None


@pytest.mark.parametrize("uri", ["", "   ", "http://host", "192.168.4.1:5000", "radio://0/80/2M"])
def test_unknown_camera_uris_list_the_accepted_forms(uri):
    with pytest.raises(ConfigError, match=r"tcp://HOST\[:PORT\]"):
        open_camera(uri)


@pytest.mark.parametrize("uri", ["", "nokov://host", "vicon", "mocks", "tcp://host:5000"])
def test_unknown_mocap_specs_list_the_accepted_forms(uri):
    with pytest.raises(ConfigError, match=r"vicon://HOST.*sim://HOST:PORT"):
        open_mocap(uri)


@pytest.mark.parametrize("spec", ["vicon://", "sim://host", "qualisys://h:x", "mock:nobody"])
def test_malformed_specs_are_config_errors(spec):
    with pytest.raises(ConfigError):
        open_mocap(spec)
