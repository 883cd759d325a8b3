"""CflibLink, the real Crazyflie adapter, driven against the simulated Crazyflies (UDP and in-process)."""

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from cfkit.errors import ConfigError, DroneRefused, LinkLost, LinkTimeout
from cfkit.io.crazyflie import CflibLink, DeadlineWorker, default_cache_dir, open_crazyflie
from cfkit.io.ports import CrazyflieLink
from cfkit.leds import ALL_ON
from cfkit.sim.crazyflie import SimCrazyflieConfig
from cfkit.sim.link_faults import LinkFaults
from tests.sim.helpers import cflib_threads, run_with_deadline, running_sim, wait_until


def test_is_a_crazyflie_link_and_touches_nothing_until_opened(tmp_path):
    link = CflibLink("radio://0/80/2M/E7E7E7E7E7", cache_dir=tmp_path / "cache")
    assert isinstance(link, CrazyflieLink)
    assert not (tmp_path / "cache").exists()
    link.close()  # closing an unopened link is fine
    with pytest.raises(ConfigError, match="not a Crazyflie URI"):
        CflibLink("E7E7E7E7E7")
    assert default_cache_dir().parts[-2:] == ("cfkit", "cflib")


def test_library_code_does_not_import_the_simulator_or_cflib():
    code = (
        "import sys, cfkit.io.crazyflie, cfkit.io.ports\n"
        "bad = [m for m in sys.modules if m.startswith(('cfkit.sim', 'cflib'))]\n"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_full_session_through_the_in_process_driver(tmp_path):
    with (
        running_sim(udp=False) as sim,
        open_crazyflie(sim.service.simlink_uris["target"], timeout_s=5.0, cache_dir=tmp_path) as link,
    ):
        state = link.state()
        np.testing.assert_allclose(state.position, sim.world.target.state.position, atol=0.02)
        assert abs(state.yaw - np.pi) < 0.05 and 3.9 < state.battery_v < 4.3
        link.set_led_bitmask(ALL_ON)
        assert sim.world.led_bitmask == ALL_ON and link.get_param("led.bitmask") == str(ALL_ON)
        started = time.monotonic()
        link.reset_estimator(timeout_s=4.0, period_ms=50)
        assert time.monotonic() - started < 3.0
        link.arm()
        link.takeoff(0.5, 0.7)
        assert wait_until(lambda: link.state().is_flying and abs(link.state().position[2] - 0.5) < 0.03, 4.0)
        goal = sim.world.target.state.position + np.array([0.3, 0.2, 0.1])
        link.go_to(goal, 2.5, 0.7)
        assert wait_until(lambda: np.linalg.norm(link.state().position - goal) < 0.04, 4.0)
        assert wait_until(lambda: abs(link.state().yaw - 2.5) < 0.05, 2.0)  # yaw is slower (120 deg/s)
        link.send_external_pose(sim.world.target.state.position, [0, 0, 0, 1])
        assert wait_until(lambda: sim.service.crazyflies["target"].ext_pose_count == 1, 4.0)
        link.land(0.7)
        assert wait_until(lambda: not sim.world.target.state.flying and sim.world.target.state.position[2] == 0.0, 4.0)
        link.close()  # idempotent


def test_streamed_velocity_then_notify_stop_hands_back_to_the_high_level_commander(tmp_path):
    with (
        running_sim(udp=False, roles=("target",)) as sim,
        CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path) as link,
    ):
        link.takeoff(0.4, 0.8)
        assert wait_until(lambda: abs(sim.world.target.state.position[2] - 0.4) < 0.03, 3.0)
        x0 = sim.world.target.state.position[0]
        for _ in range(15):
            link.send_velocity_setpoint([0.4, 0.0, 0.0], 0.0)
            time.sleep(0.05)
        assert sim.world.target.state.position[0] > x0 + 0.1
        link.send_notify_setpoint_stop()
        link.land(1.0)
        assert wait_until(lambda: not sim.world.target.state.flying, 3.0)
        assert sim.service.crazyflies["target"].state.name != "LOCKED"


def test_parameter_errors_are_config_errors(tmp_path):
    with (
        running_sim(udp=False, roles=("target",)) as sim,
        CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path) as link,
    ):
        with pytest.raises(ConfigError, match=r"no parameter 'led\.nope'"):
            link.set_param("led.nope", 1)
        with pytest.raises(ConfigError, match="read-only"):
            link.set_param("firmware.revision0", 1)
        with pytest.raises(ConfigError, match="uint8"):
            link.set_led_bitmask(256)
        with pytest.raises(ConfigError, match="finite"):
            link.takeoff(float("nan"), 1.0)


def test_reconnects_use_the_toc_cache(tmp_path):
    with running_sim(udp=False, roles=("target",)) as sim:
        cf = sim.service.crazyflies["target"]
        uri = sim.service.simlink_uris["target"]
        with CflibLink(uri, cache_dir=tmp_path):
            fetched = cf.toc_item_requests
        assert fetched == len(cf.log_toc) + len(cf.param_toc)
        assert len(list(tmp_path.glob("*.json"))) == 2  # log and param TOCs, under distinct CRCs
        with CflibLink(uri, cache_dir=tmp_path):
            assert cf.toc_item_requests == fetched  # nothing fetched again


def test_open_times_out_where_nothing_answers(tmp_path):
    before = cflib_threads()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # bound, so no ICMP: just silence
        silent.bind(("127.0.0.1", 0))
        link = CflibLink(f"udp://127.0.0.1:{silent.getsockname()[1]}", cache_dir=tmp_path)
        started = time.monotonic()
        with pytest.raises(LinkTimeout, match=r"udp://127.0.0.1:\d+ did not answer within 1 s"):
            link.open(1.0)
        assert time.monotonic() - started < 3.5  # the deadline plus cflib's own close
    assert wait_until(lambda: cflib_threads() == before, 2.0), cflib_threads()


def test_a_connect_given_up_on_before_cflib_started_leaves_no_thread(tmp_path, monkeypatch):
    # A slow machine: cflib's open_link reaches the driver only after the connect's deadline passed, and starts
    # its driver and incoming thread after CflibLink gave up on the connection.
    import cflib.crtp

    real, gave_up = cflib.crtp.get_link_driver, threading.Event()
    monkeypatch.setattr(cflib.crtp, "get_link_driver", lambda *a, **k: (gave_up.wait(10.0), real(*a, **k))[1])
    before = cflib_threads()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        try:
            with pytest.raises(LinkTimeout):
                CflibLink(f"udp://127.0.0.1:{silent.getsockname()[1]}", cache_dir=tmp_path).open(0.05)
        finally:
            gave_up.set()  # only now does cflib get its driver
        assert wait_until(lambda: cflib_threads() == before, 3.0), cflib_threads()


def test_open_fails_fast_where_the_port_is_closed(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    started = time.monotonic()
    with pytest.raises(LinkTimeout, match="connection refused"):
        CflibLink(f"udp://127.0.0.1:{port}", cache_dir=tmp_path).open(5.0)
    assert time.monotonic() - started < 4.0


def test_a_drone_gone_after_its_first_answer_fails_the_open_at_once(tmp_path):
    # It answers (cflib counts the link as up), then its port closes before the table of contents came.
    drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    drone.bind(("127.0.0.1", 0))
    drone.settimeout(5.0)

    def answer_once() -> None:
        with drone:
            try:
                data, peer = drone.recvfrom(64)
                drone.sendto(data, peer)
            except OSError:
                pass

    threading.Thread(target=answer_once, daemon=True).start()
    with pytest.raises(LinkLost, match="lost the link to Crazyflie"):  # unfixed: LinkTimeout after the 5 s
        run_with_deadline(lambda: CflibLink(f"udp://127.0.0.1:{drone.getsockname()[1]}", cache_dir=tmp_path).open(5.0),
                          4.0)


class DropFirstReplyProxy:
    """A UDP relay between cflib and a simulated Crazyflie that loses the drone's first reply.

    Stock cflib never resends the link-source request over UDP, so one lost datagram stalls its connect.
    """

    def __init__(self, server_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.upstream.connect(("127.0.0.1", server_port))
        self.upstream.settimeout(0.1)
        self.client = None
        self.dropped = 0
        self.stop = threading.Event()
        self.threads = [
            threading.Thread(target=self._up, daemon=True),
            threading.Thread(target=self._down, daemon=True),
        ]
        for t in self.threads:
            t.start()

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _up(self):
        while not self.stop.is_set():
            try:
                data, self.client = self.sock.recvfrom(64)
                self.upstream.send(data)
            except OSError:
                pass

    def _down(self):
        while not self.stop.is_set():
            try:
                data = self.upstream.recv(64)
            except OSError:
                continue
            if self.dropped == 0:
                self.dropped = 1
                continue
            if self.client is not None:
                self.sock.sendto(data, self.client)

    def close(self):
        self.stop.set()
        for t in self.threads:
            t.join(1.0)
        self.sock.close()
        self.upstream.close()


def test_open_times_out_when_the_first_reply_is_lost(tmp_path):
    with running_sim(roles=("target",)) as sim:
        before = cflib_threads()
        proxy = DropFirstReplyProxy(sim.service.servers["target"].port)
        try:
            started = time.monotonic()
            with pytest.raises(LinkTimeout, match="did not answer within 1 s"):
                CflibLink(f"udp://127.0.0.1:{proxy.port}", cache_dir=tmp_path).open(1.0)
            assert time.monotonic() - started < 3.5
            assert proxy.dropped == 1
        finally:
            proxy.close()
        assert wait_until(lambda: cflib_threads() == before, 2.0), cflib_threads()


def test_stale_state_is_a_timeout_and_a_dead_link_is_lost(tmp_path):
    with running_sim(roles=("target",)) as sim:
        link = CflibLink(sim.service.endpoints()["target"], cache_dir=tmp_path, stale_after_s=0.3)
        link.open(5.0)
        try:
            link.state()
            sim.runtime.stop()  # the firmware stops logging (the link itself stays up)
            assert wait_until(lambda: _raises(link.state, LinkTimeout), 1.5)
            sim.runtime.start()
            assert wait_until(lambda: not _raises(link.state, LinkTimeout), 1.5)
            sim.service.servers["target"].stop()  # the drone is gone
            # cflib notices at its next send (the ICMP refusal); on a loaded 2-core machine that took over 3 s once,
            # and until it does the state only goes stale (LinkTimeout), which CI hit once.
            assert wait_until(lambda: _raises(link.state, LinkLost, meanwhile=LinkTimeout), 10.0)
            with pytest.raises(LinkLost, match="lost the link to Crazyflie at udp://"):
                link.set_led_bitmask(0x80)
            with pytest.raises(LinkLost):
                link.send_position_setpoint([0, 0, 0.5], 0.0)
            assert not link.stats().connected
        finally:
            link.close()
            link.close()


def test_the_link_quality_over_udp_is_the_share_of_pings_answered(tmp_path):
    # cflib's UDP driver reports no link quality: the figure was 100 % whatever the loss.
    with running_sim(roles=("target",)) as sim, open_crazyflie(sim.service.endpoints()["target"], 5.0,
                                                                 tmp_path) as link:
        assert wait_until(lambda: link.stats().pings_sent >= 20, 10.0)
        stats = link.stats()
        # An echo handled before cflib reports its ping sent is still an answer.
        assert stats.quality == 100.0 and stats.pings_lost == 0 and 0 < stats.latency_ms < 500
    with running_sim(faults=LinkFaults(loss=0.1, seed=3), roles=("target",)) as sim, open_crazyflie(
            sim.service.endpoints()["target"], 5.0, tmp_path) as link:
        assert wait_until(lambda: link.stats().pings_sent >= 40, 10.0)
        stats = link.stats()
        # 10 % each way: about 81 % of the round trips come back.
        assert stats.pings_lost >= 3 and 50 < stats.quality < 100 and stats.connected


def _raises(fn, error, meanwhile=()) -> bool:
    """Whether `fn` raises `error`; an exception in `meanwhile` counts as not yet."""
    try:
        fn()
    except error:
        return True
    except meanwhile:
        return False
    return False


def test_low_battery_is_visible(tmp_path):
    configs = {"target": SimCrazyflieConfig(battery_charge=0.02)}
    with (
        running_sim(udp=False, roles=("target",), configs=configs) as sim,
        CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path) as link,
    ):
        assert link.state().battery_v < 3.2


def test_arming_a_brushless_and_refusal_once_locked(tmp_path):
    configs = {"target": SimCrazyflieConfig(require_arming=True)}
    with (
        running_sim(udp=False, roles=("target",), configs=configs) as sim,
        CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path) as link,
    ):
        assert not link.state().supervisor & 0b10
        link.takeoff(0.5, 1.0)  # not armed: the motors stay off
        assert not wait_until(lambda: sim.world.target.state.flying, 0.3)
        link.arm()
        assert link.state().supervisor & 0b10
        link.arm(False)
        assert not link.state().supervisor & 0b10
        link._live().supervisor.send_emergency_stop()
        assert wait_until(lambda: link.state().is_locked_or_crashed, 4.0)
        with pytest.raises(DroneRefused, match="refused to arm: it is locked"):
            link.arm()


def test_leaving_on_an_error_lands_first(tmp_path):
    with running_sim(udp=False, roles=("target",)) as sim:
        with (
            pytest.raises(RuntimeError, match="boom"),
            CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path) as link,
        ):
            link.takeoff(0.5, 0.8)
            assert wait_until(lambda: sim.world.target.state.position[2] > 0.45, 3.0)
            raise RuntimeError("boom")
        cf = sim.service.crazyflies["target"]
        assert sim.world.target.state.position[2] == 0.0 and cf.state.name != "LOCKED"
        assert not cf.motors.falling  # landed, not dropped


def test_a_parameter_write_without_echo_times_out(tmp_path):
    from cfkit.sim import cflib_driver
    from cfkit.sim.link_faults import LinkFaults

    with running_sim(udp=False, roles=("target",)) as sim:
        uri = sim.service.simlink_uris["target"]
        link = CflibLink(uri, cache_dir=tmp_path)
        link.open(5.0)
        try:
            cflib_driver.set_faults(uri, LinkFaults(loss=1.0, arq=False))  # every packet vanishes; cflib resends
            started = time.monotonic()
            with pytest.raises(LinkTimeout, match=r"parameter led\.bitmask.*did not answer within 0.5 s"):
                link.set_param("led.bitmask", 0x81, timeout_s=0.5)
            assert time.monotonic() - started < 1.0
        finally:
            link.close()


def test_the_deadline_worker_returns_raises_and_refuses_after_a_call_that_never_returns():
    worker = DeadlineWorker("cfkit-test-worker", timeout_s=0.2)
    assert worker.call(lambda a, b: a + b, 2, 3) == 5
    with pytest.raises(KeyError):
        worker.call({}.__getitem__, "missing")
    assert worker.call(lambda: worker.call(lambda: 7)) == 7  # from its own thread: run there, not queued behind
    release = threading.Event()
    try:
        with pytest.raises(TimeoutError, match=r"no return within 0\.2 s"):
            worker.call(release.wait)
        assert worker.stuck
        with pytest.raises(TimeoutError, match="an earlier call did not return"):
            worker.call(lambda: 1)  # refused at once: it would wait behind the stuck one
        assert worker._thread.daemon  # a stuck call never holds up the exit
    finally:
        release.set()
        worker.close()


def _refused_sends(driver):
    """What the UDP driver does once the drone is gone: the send reports the link error from inside itself (under
    cflib's send lock), and the driver's close takes a while (it joins its receive thread, up to 1 s)."""
    close = driver.close

    def send_packet(pk) -> None:
        if driver._error_cb is not None:
            driver._error_cb("UdpDriver: Could not send packet to Crazyflie\nException: [Errno 111] Connection refused")

    def slow_close() -> None:
        close()
        time.sleep(0.3)  # long enough for cflib's ping thread (every 0.1 s) to queue for the send lock

    driver.send_packet = send_packet
    driver.close = slow_close


def test_a_link_error_met_while_sending_is_a_lost_link_not_a_deadlock(tmp_path):
    with running_sim(udp=False, roles=("target",)) as sim:
        before = cflib_threads()
        link = CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path)
        link.open(5.0)
        try:
            _refused_sends(link._cf.link)
            # Unfixed, cflib's handler ran here, on the sending thread: it waited for the ping thread, which waited
            # for the send lock this thread held, for good.
            with pytest.raises(LinkLost, match="Could not send packet"):
                run_with_deadline(lambda: link.land(1.0), 5.0)
            with pytest.raises(LinkLost):
                link.send_position_setpoint([0, 0, 0.5], 0.0)
            assert not link.stats().connected
        finally:
            run_with_deadline(link.close, 5.0)
        assert wait_until(lambda: cflib_threads() == before, 3.0), cflib_threads()


def test_a_send_that_never_returns_loses_the_link_within_the_send_deadline(tmp_path):
    before = cflib_threads()
    with running_sim(udp=False, roles=("target",)) as sim:
        link = CflibLink(sim.service.simlink_uris["target"], cache_dir=tmp_path, send_timeout_s=0.3)
        link.open(5.0)
        release = threading.Event()
        try:
            link._cf.link.send_packet = lambda pk: release.wait()  # a driver stuck in its send, holding the lock
            with pytest.raises(LinkLost, match=r"cflib did not return from a send within 0\.3 s"):
                run_with_deadline(lambda: link.land(1.0), 5.0)
            with pytest.raises(LinkLost, match="did not return"):
                run_with_deadline(lambda: link.stop(), 1.0)  # refused at once, not another 0.3 s
            run_with_deadline(link.close, 2.0)  # without cflib's close, which would wait for the same lock
        finally:
            release.set()
        # The driver returns at last: cflib's close, queued behind the stuck send, ends cflib's threads.
        assert wait_until(lambda: cflib_threads() == before, 5.0), cflib_threads()
