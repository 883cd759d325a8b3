"""The simulated firmware, packet by packet, in virtual time (no sockets, no threads, no cflib)."""

import errno
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cfkit.leds import ALL_ON
from cfkit.sim.cf_platform import PROTOCOL_VERSION
from cfkit.sim.cf_supervisor import (
    BIT_ARMED,
    BIT_CAN_FLY,
    BIT_FLYING,
    BIT_HL_DISABLED,
    BIT_HL_FLYING,
    BIT_LOCKED,
    SupervisorState,
)
from cfkit.sim.crazyflie import SimCrazyflie, SimCrazyflieConfig
from cfkit.sim.crtp import build, parse
from cfkit.sim.dynamics import DynamicsParams
from cfkit.sim.world import SimWorld

DT = 0.01


class Bench:
    """A world and one firmware, stepped by hand; unsolicited packets are collected in `downlink`."""

    def __init__(self, role="target", config=None, flying=False):
        self.world = SimWorld(flying=flying, params=DynamicsParams(wobble_position_m=0.0, wobble_attitude_rad=0.0))
        self.cf = SimCrazyflie(self.world, role, config)
        self.drone = getattr(self.world, role)
        self.downlink = []
        self.cf.attach(self.downlink.append)
        self.run(DT)  # one firmware cycle: the supervisor passes its checks (and auto-arms)

    def run(self, seconds):
        for _ in range(round(seconds / DT)):
            self.world.step(DT)
            self.cf.tick(DT)

    def send(self, port, channel, payload=b""):
        return [parse(r) for r in self.cf.receive(build(port, channel, payload))]

    def takeoff(self, height=0.5, duration=1.0):
        return self.send(8, 0, struct.pack("<BBff?f", 7, 0, height, 0.0, True, duration))

    def land(self, duration=1.0):
        return self.send(8, 0, struct.pack("<BBff?f", 8, 0, 0.0, 0.0, True, duration))

    def position_setpoint(self, x, y, z, yaw_deg=0.0):
        self.send(7, 0, struct.pack("<Bffff", 7, x, y, z, yaw_deg))

    def param_id(self, name):
        return self.cf.param_toc.id_of(name)

    def info(self):
        return self.cf.supervisor_info


def test_connection_handshake_answers_as_the_firmware():
    b = Bench()
    source = b.send(15, 1, b"\x00")
    assert source[0].payload[:18] == b"Bitcraze Crazyflie" and len(source[0].payload) == 30
    version = b.send(13, 1, b"\x00")[0]
    assert version.payload[0] == 0 and struct.unpack("<i", version.payload[1:5])[0] == PROTOCOL_VERSION == 12
    reset = b.send(5, 1, b"\x05")[0]
    assert reset == (5, 1, bytes([5, 0, 0]))  # at least 3 bytes: cflib reads payload[0..1]
    assert b.send(4, 0, b"\x01")[0] == (4, 0, bytes([1, 0]))  # no memories
    info = b.send(5, 0, b"\x03")[0].payload
    count, crc = struct.unpack("<HI", info[1:7])
    assert count == len(b.cf.log_toc) and crc == b.cf.log_toc.crc
    ping = b"\x00" + struct.pack("<d", 12.5)
    assert b.send(15, 0, ping)[0] == (15, 0, ping)
    assert b.send(15, 3) == [] and b.send(15, 2, b"x") == []


def test_param_read_write_echo_and_errors():
    b = Bench()
    led = b.param_id("led.bitmask")
    reply = b.send(2, 2, struct.pack("<HB", led, ALL_ON))[0]
    assert reply == (2, 2, struct.pack("<HB", led, ALL_ON))  # the echo
    assert b.world.led_bitmask == ALL_ON
    assert b.send(2, 1, struct.pack("<H", led))[0].payload == struct.pack("<HBB", led, 0, ALL_ON)
    ro = b.param_id("firmware.revision0")
    assert b.send(2, 2, struct.pack("<HI", ro, 1)) == []  # read-only: no reply at all
    assert b.send(2, 1, struct.pack("<H", 999))[0].payload == struct.pack("<HB", 999, errno.ENOENT)
    # set by name, with the type check
    ok = b.send(2, 3, b"\x00led\x00bitmask\x00" + bytes([0x08, 0x80]))[0]
    assert ok.payload == b"\x00led\x00bitmask\x00\x00" and b.world.led_bitmask == 0x80
    bad = b.send(2, 3, b"\x00led\x00bitmask\x00" + bytes([0x06]) + struct.pack("<f", 1.0))[0]
    assert bad.payload[-1] == errno.EINVAL
    assert b.send(2, 3, b"\x00no\x00such\x00\x08\x01")[0].payload[-1] == errno.ENOENT


def test_observer_led_param_does_not_touch_the_target_leds():
    b = Bench(role="observer")
    before = b.world.led_bitmask
    b.send(2, 2, struct.pack("<HB", b.param_id("led.bitmask"), ALL_ON))
    assert b.world.led_bitmask == before and b.cf.param("led.bitmask") == ALL_ON


def test_extended_types_defaults_and_persistent_storage():
    b = Bench()
    pid = b.param_id("supervisor.prefltTimeout")
    assert b.send(2, 3, struct.pack("<BH", 7, pid))[0].payload == struct.pack("<BHBB", 7, pid, 0, 1)
    led = b.param_id("led.bitmask")
    assert b.send(2, 3, struct.pack("<BH", 7, led))[0].payload == struct.pack("<BHBB", 7, led, 0, 0)
    assert b.send(2, 3, struct.pack("<BH", 8, pid))[0].payload == struct.pack("<BHBH", 8, pid, 0, 30000)
    b.send(2, 2, struct.pack("<HH", pid, 12000))
    assert b.send(2, 3, struct.pack("<BH", 4, pid))[0].payload == struct.pack("<BHBH", 4, pid, 0, 30000)
    assert b.send(2, 3, struct.pack("<BH", 3, pid))[0].payload[-1] == 0
    assert b.send(2, 3, struct.pack("<BH", 4, pid))[0].payload == struct.pack("<BHBHH", 4, pid, 1, 30000, 12000)
    b.cf.reboot()
    assert b.cf.param("supervisor.prefltTimeout") == 12000  # loaded from "EEPROM" at boot
    assert b.send(2, 3, struct.pack("<BH", 3, led))[0].payload[-1] == errno.ENOENT  # not persistent


def test_log_blocks_stream_at_their_period_with_a_ms_timestamp():
    b = Bench()
    z = b.cf.log_toc.id_of("stateEstimate.z")
    vbat = b.cf.log_toc.id_of("pm.vbat")
    info = b.cf.log_toc.id_of("supervisor.info")
    create = struct.pack("<BB", 6, 1) + struct.pack("<BH", 7, z) + struct.pack("<BH", 8, vbat)  # vbat as FP16
    assert b.send(5, 1, create)[0].payload == bytes([6, 1, 0])
    assert b.send(5, 1, create)[0].payload == bytes([6, 1, errno.EEXIST])
    assert b.send(5, 1, struct.pack("<BBBH", 7, 1, 2, info))[0].payload == bytes([7, 1, 0])
    assert b.send(5, 1, bytes([3, 1, 5]))[0].payload == bytes([3, 1, 0])  # every 50 ms
    b.downlink.clear()
    b.run(1.0)
    data = [parse(p) for p in b.downlink]
    assert all(p.port == 5 and p.channel == 2 and p.payload[0] == 1 for p in data)
    assert len(data) == 20
    stamps = [int.from_bytes(p.payload[1:4], "little") for p in data]
    assert np.allclose(np.diff(stamps), 50, atol=1)
    z_val, vbat_val, info_val = struct.unpack("<feH", data[-1].payload[4:])
    assert abs(z_val) < 0.02 and 3.5 < vbat_val < 4.3 and info_val == b.info()
    assert b.send(5, 1, bytes([4, 1]))[0].payload == bytes([4, 1, 0])
    b.downlink.clear()
    b.run(0.2)
    assert b.downlink == []
    assert b.send(5, 1, bytes([2, 1]))[0].payload == bytes([2, 1, 0])
    assert b.send(5, 1, bytes([3, 1, 5]))[0].payload == bytes([3, 1, errno.ENOENT])


def test_log_block_limits():
    b = Bench()
    x = b.cf.log_toc.id_of("stateEstimate.x")
    seven_floats = b"".join(struct.pack("<BH", 7, x) for _ in range(7))  # 28 bytes > 26
    assert b.send(5, 1, bytes([6, 1]) + seven_floats)[0].payload == bytes([6, 1, errno.E2BIG])
    assert b.send(5, 1, bytes([6, 2]) + struct.pack("<BH", 7, 9999))[0].payload == bytes([6, 2, errno.ENOENT])
    for i in range(16):
        assert b.send(5, 1, bytes([6, 10 + i]) + struct.pack("<BH", 7, x))[0].payload[2] == 0
    assert b.send(5, 1, bytes([6, 40]) + struct.pack("<BH", 7, x))[0].payload[2] == errno.ENOMEM
    assert b.send(5, 1, bytes([0, 3]))[0].payload == bytes([0, 3, errno.ENOEXEC])  # v1 create: removed
    assert b.send(5, 1, b"\x05")[0].payload[2] == 0
    assert b.cf.log_blocks.active == 0


def test_high_level_takeoff_go_to_land_and_the_supervisor_bits():
    b = Bench()
    assert b.info() & (1 << BIT_ARMED) and b.info() & (1 << BIT_CAN_FLY)  # auto-armed, as a Crazyflie 2.1
    assert b.info() & (1 << BIT_HL_DISABLED) and not b.info() & (1 << BIT_FLYING)
    assert b.takeoff(0.5, 1.0)[0].payload == bytes([7, 0, 0, 0])
    b.run(2.5)
    assert abs(b.drone.state.position[2] - 0.5) < 0.02
    assert b.cf.state == SupervisorState.FLYING and b.info() & (1 << BIT_FLYING) and b.info() & (1 << BIT_HL_FLYING)
    start = b.drone.state.position.copy()
    b.send(8, 0, struct.pack("<BBBBfffff", 12, 0, 1, 0, 0.4, -0.3, 0.2, 0.0, 1.5))  # relative go_to
    b.run(3.0)
    np.testing.assert_allclose(b.drone.state.position, start + np.array([0.4, -0.3, 0.2]), atol=0.02)
    estimate, _ = b.cf.state_estimate()
    np.testing.assert_allclose(estimate, b.drone.position, atol=0.02)
    assert b.land(1.5)[0].payload[3] == 0
    b.run(2.0)
    assert b.drone.state.position[2] == 0.0 and not b.drone.state.flying  # the motors stop after a landing
    b.run(2.5)
    assert b.cf.state == SupervisorState.LANDED
    b.run(3.5)
    assert b.cf.state == SupervisorState.READY_TO_FLY  # reset after the landed timeout, and armed again


def test_go_to_needs_a_flying_drone_and_unknown_commands_are_refused():
    b = Bench()
    assert b.send(8, 0, struct.pack("<BBBBfffff", 12, 0, 0, 0, 1, 1, 1, 0, 1))[0].payload[3] == errno.EPERM
    assert b.send(8, 0, bytes([11, 0]) + bytes(28))[0].payload[3] == errno.ENOEXEC  # spiral: not simulated
    b.send(2, 2, struct.pack("<HB", b.param_id("hlCommander.groupmask"), 0b10))
    b.send(8, 0, struct.pack("<BBff?f", 7, 0b01, 0.5, 0.0, True, 1.0))  # another group's takeoff
    b.run(0.5)
    assert not b.drone.state.flying


def test_streamed_setpoints_and_the_watchdog():
    b = Bench()
    for _ in range(100):  # 1 s of position setpoints at 100 Hz
        b.position_setpoint(0.3, 0.0, 0.6)
        b.run(DT)
    assert b.cf.state == SupervisorState.FLYING
    # Stop streaming while moving sideways: a fresh velocity stream, then silence.
    for _ in range(20):
        b.send(7, 0, struct.pack("<Bffff", 8, 0.5, 0.0, 0.0, 0.0))
        b.run(DT)
    b.run(0.45)
    assert b.cf.state == SupervisorState.FLYING
    b.run(0.2)  # > 0.5 s without a setpoint: level out
    assert b.cf.state == SupervisorState.WARNING_LEVEL_OUT
    z = b.drone.state.position[2]
    assert z > 0.4
    b.run(0.8)
    assert abs(b.drone.state.velocity[0]) < 0.05  # horizontal motion stopped
    assert abs(b.drone.state.position[2] - z) < 0.02  # altitude held
    assert b.drone.state.flying
    b.run(0.6)  # > 2 s: motors off, the drone falls, the supervisor locks
    assert not b.drone.state.flying
    b.run(1.0)
    assert b.drone.state.position[2] == 0.0
    assert b.cf.state == SupervisorState.LOCKED and b.info() & (1 << BIT_LOCKED)
    assert b.takeoff()[0].payload[3] == errno.EPERM  # locked until restarted
    b.cf.reboot()
    b.run(DT)
    assert b.takeoff()[0].payload[3] == 0


def test_a_fresh_setpoint_ends_the_level_out():
    b = Bench()
    for _ in range(50):
        b.position_setpoint(0.0, 0.0, 0.5)
        b.run(DT)
    b.run(0.7)
    assert b.cf.state == SupervisorState.WARNING_LEVEL_OUT
    for _ in range(300):
        b.position_setpoint(0.6, 0.0, 0.5)
        b.run(DT)
    assert b.cf.state == SupervisorState.FLYING and abs(b.drone.state.position[0] - 0.6) < 0.03


def test_streaming_holds_the_priority_until_notify_setpoint_stop():
    b = Bench()
    b.takeoff(0.5, 1.0)
    b.run(1.5)
    for _ in range(100):
        b.position_setpoint(0.3, 0.0, 0.7)
        b.run(DT)
    assert b.info() & (1 << BIT_HL_DISABLED)  # the stream disabled the planner
    assert b.land(1.0)[0].payload[3] == errno.EBUSY
    b.send(7, 1, struct.pack("<BI", 0, 0))  # notify-setpoint-stop
    assert b.land(1.0)[0].payload[3] == 0  # the high-level commander takes over from where the drone is
    b.run(1.5)
    assert b.drone.state.position[2] == 0.0 and abs(b.drone.state.position[0] - 0.3) < 0.03


def test_land_needs_a_planner_that_flew():
    b = Bench()
    for _ in range(100):  # took off by streaming only: the planner never flew
        b.position_setpoint(0.6, 0.0, 0.4)
        b.run(DT)
    b.send(7, 1, struct.pack("<BI", 0, 0))
    assert b.land(1.0)[0].payload[3] == errno.EPERM
    assert b.takeoff(0.6, 1.0)[0].payload[3] == 0  # but a takeoff from the hover is accepted
    b.run(1.5)
    assert abs(b.drone.state.position[2] - 0.6) < 0.03


def test_hover_setpoint_moves_in_the_body_frame():
    b = Bench()  # the target faces -x (yaw = pi)
    for _ in range(200):
        b.send(7, 0, struct.pack("<Bffff", 10, 0.3, 0.0, 0.0, 0.4))  # forward 0.3 m/s at 0.4 m
        b.run(DT)
    assert b.drone.state.velocity[0] < -0.25 and abs(b.drone.state.position[2] - 0.4) < 0.05


def test_emergency_stops():
    b = Bench()
    b.takeoff()
    b.run(1.5)
    b.send(9, 1, bytes([3]))
    b.run(0.6)
    assert b.drone.state.position[2] == 0.0 and b.cf.state == SupervisorState.LOCKED
    b = Bench()
    b.takeoff()
    b.run(1.5)
    b.send(2, 2, struct.pack("<HB", b.param_id("stabilizer.stop"), 1))
    b.run(DT)
    assert not b.drone.state.flying
    b = Bench()
    b.takeoff()
    b.send(9, 1, bytes([4]))  # emergency-stop watchdog armed, never refreshed
    b.run(0.9)
    assert b.drone.state.flying
    b.run(0.2)
    assert not b.drone.state.flying


def test_arming_when_required():
    b = Bench(config=SimCrazyflieConfig(require_arming=True))
    assert not b.info() & (1 << BIT_ARMED) and b.info() & 1  # can be armed
    assert b.takeoff()[0].payload[3] == errno.EPERM
    assert b.send(9, 1, bytes([1, 1]))[0].payload == bytes([0x81, 1, 1])
    assert b.info() & (1 << BIT_ARMED)
    assert b.takeoff()[0].payload[3] == 0
    b.run(1.2)
    assert b.drone.state.position[2] > 0.4
    bitfield = b.send(9, 0, bytes([0x0C]))[0].payload
    assert bitfield[0] == 0x8C and struct.unpack("<H", bitfield[1:])[0] == b.info()
    assert b.send(9, 0, bytes([5]))[0].payload == bytes([0x85, 1])  # is flying


def test_battery_drains_faster_in_flight_and_low_battery_shows():
    ground = Bench()
    flight = Bench()
    flight.takeoff()
    ground.run(10.0)
    flight.run(10.0)
    assert flight.cf.battery.charge < ground.cf.battery.charge - 0.015
    vbat = flight.cf.log_toc.id_of("pm.vbat")
    assert flight.cf.log_toc.entries[vbat].read() < ground.cf.log_toc.entries[vbat].read() - 0.2  # sag under load
    low = Bench(config=SimCrazyflieConfig(battery_charge=0.02))
    toc = low.cf.log_toc
    assert toc.entries[toc.id_of("pm.vbat")].read() < 3.2
    low.run(5.5)
    assert toc.entries[toc.id_of("pm.state")].read() == 3  # low power


def test_kalman_reset_makes_the_variances_jump_and_converge():
    b = Bench()
    var = b.cf.log_toc.entries[b.cf.log_toc.id_of("kalman.varPX")]
    assert var.read() < 1e-3
    b.send(2, 2, struct.pack("<HB", b.param_id("kalman.resetEstimation"), 1))
    assert var.read() > 100
    estimate, _ = b.cf.state_estimate()
    assert np.linalg.norm(estimate - b.drone.position) > 0.5  # reset to kalman.initialX/Y/Z = 0
    assert b.cf.param("kalman.resetEstimation") == 0  # the estimator clears the flag itself
    b.run(1.0)
    assert var.read() < 1e-3
    estimate, _ = b.cf.state_estimate()
    assert np.linalg.norm(estimate - b.drone.position) < 0.01


def test_external_pose_pulls_the_estimate():
    b = Bench()
    truth = b.drone.position
    for _ in range(50):
        b.send(6, 1, struct.pack("<B7f", 8, truth[0] + 0.1, truth[1], truth[2], 0, 0, 0, 1))
        b.run(DT)
    estimate, _ = b.cf.state_estimate()
    assert 0.07 < estimate[0] - truth[0] < 0.11
    assert b.cf.ext_pose_count == 50 and abs(b.cf.ext_position[0] - truth[0] - 0.1) < 1e-6
    b.run(1.5)  # no more poses: the onboard positioning wins again
    estimate, _ = b.cf.state_estimate()
    assert abs(estimate[0] - truth[0]) < 0.01


def test_close_link_zero_setpoint_cuts_the_motors():
    b = Bench()
    b.takeoff()
    b.run(1.5)
    b.send(3, 0, struct.pack("<fffH", 0, 0, 0, 0))  # what cflib's close_link sends
    assert not b.drone.state.flying


def test_a_world_built_hovering_boots_flying_and_holds_position():
    b = Bench(flying=True)
    start = b.drone.state.position.copy()
    b.run(3.0)  # no watchdog: the planner holds the hover
    assert b.cf.state == SupervisorState.FLYING
    np.testing.assert_allclose(b.drone.state.position, start, atol=0.01)


PACKETS = st.one_of(
    st.binary(max_size=40),
    # valid headers of the ports the firmware handles, with short or odd payloads
    st.tuples(st.sampled_from([0, 2, 3, 4, 5, 6, 7, 8, 9, 13, 15]), st.integers(0, 3), st.binary(max_size=31)).map(
        lambda t: build(t[0], t[1], b"") + t[2]
    ),
)

FLOATS = st.floats(width=32, allow_nan=True, allow_infinity=True)
# Well-formed commands with hostile numbers: NaN heights, infinite durations, setpoints far away.
COMMANDS = st.one_of(
    st.tuples(st.sampled_from([7, 8]), FLOATS, FLOATS, st.booleans(), FLOATS).map(
        lambda t: build(8, 0, struct.pack("<BBff?f", t[0], 0, t[1], t[2], t[3], t[4]))
    ),
    st.tuples(st.booleans(), st.booleans(), st.lists(FLOATS, min_size=5, max_size=5)).map(
        lambda t: build(8, 0, struct.pack("<BBBB5f", 12, 0, t[0], t[1], *t[2]))
    ),
    st.tuples(st.sampled_from([1, 2, 4, 5, 7, 8, 9, 10]), st.lists(FLOATS, min_size=4, max_size=4)).map(
        lambda t: build(7, 0, struct.pack("<B4f", t[0], *t[1]))
    ),
    st.lists(FLOATS, min_size=7, max_size=7).map(lambda v: build(6, 1, struct.pack("<B7f", 8, *v))),
    st.lists(FLOATS, min_size=3, max_size=3).map(lambda v: build(6, 0, struct.pack("<3f", *v))),
    st.tuples(st.integers(0, 40), st.binary(min_size=1, max_size=8)).map(
        lambda t: build(2, 2, struct.pack("<H", t[0]) + t[1])
    ),
    st.binary(max_size=29).map(lambda data: build(2, 3, bytes([0]) + data)),  # set-by-name, NULs or not
    st.sampled_from(
        [
            build(8, 0, struct.pack("<BBff?f", 7, 0, 0.5, 0.0, True, 0.5)),
            build(7, 1, bytes(5)),
            build(9, 1, bytes([1, 1])),
            build(3, 0, struct.pack("<fffH", 5.0, -5.0, 30.0, 45000)),
        ]
    ),
)


_FUZZ_WORLD = SimWorld(flying=False)  # one world for every example: building a world costs ~0.1 s
_FUZZ_CF = SimCrazyflie(_FUZZ_WORLD)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(PACKETS, COMMANDS), max_size=16))
def test_random_bytes_never_crash_the_firmware(packets):
    world, cf = _FUZZ_WORLD, _FUZZ_CF
    cf.reboot()
    for raw in packets:
        replies = cf.receive(raw)
        assert all(1 <= len(r) <= 31 for r in replies)
        for _ in range(5):
            world.step(DT)
            cf.tick(DT)
    assert np.all(np.isfinite(world.target.state.position)) and world.target.state.position[2] >= 0.0


@pytest.mark.parametrize("port", [2, 5, 6, 7, 8, 9, 13])
def test_truncated_commands_are_counted_not_raised(port):
    b = Bench()
    before = b.cf.malformed
    replies = {cmd: b.cf.receive(build(port, 1 if port in (5, 9) else 0, bytes([cmd]))) for cmd in range(16)}
    if port == 5:  # log control answers a command without its block id with ENOENT, as log.c does
        assert all(parse(r[0]).payload[2] == errno.ENOENT for cmd, r in replies.items() if cmd != 5)
    else:
        assert b.cf.malformed > before
