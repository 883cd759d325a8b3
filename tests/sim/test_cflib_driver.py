"""Stock cflib through the in-process driver (`simlink://`), with the emulated radio's loss and latency."""

import itertools
import threading

import cflib.crtp
import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from cfkit.errors import ConfigError
from cfkit.io.crazyflie import CflibLink
from cfkit.sim import cflib_driver
from cfkit.sim.link_faults import LinkFaults
from tests.sim.helpers import init_cflib, run_with_deadline, running_sim, stock_cflib_flight, wait_until


def test_register_driver_is_idempotent():
    init_cflib()
    init_cflib()
    cflib_driver.register_driver()
    assert cflib.crtp.CLASSES.count(cflib_driver.SimLinkDriver) == 1


def test_unknown_name_fails_the_connection_with_a_clear_message():
    init_cflib()
    with pytest.raises(Exception, match="no simulated Crazyflie named 'nobody'"):
        run_with_deadline(lambda: SyncCrazyflie("simlink://nobody", cf=Crazyflie()).open_link(), 5)


def test_other_uris_fall_through_to_other_drivers():
    with pytest.raises(cflib.crtp.exceptions.WrongUriType):
        cflib_driver.SimLinkDriver().connect("udp://127.0.0.1:1", None, None)


def test_endpoint_names_are_unique():
    with running_sim(udp=False) as sim:
        uri = sim.service.simlink_uris["target"]
        with pytest.raises(ValueError, match="already registered"):
            cflib_driver.register_endpoint(uri.split("//")[1], sim.service.crazyflies["target"])
    assert uri not in cflib_driver.registered()


def test_stock_cflib_flies_through_the_in_process_driver_with_ten_percent_radio_loss(tmp_path):
    faults = LinkFaults(loss=0.1, latency_s=0.002, seed=3)
    with running_sim(faults=faults, udp=False) as sim:
        figures = run_with_deadline(
            lambda: stock_cflib_flight(sim.service.simlink_uris["target"], str(tmp_path), sim.world), 25
        )
    assert figures["connect_s"] < 2.0
    # Link-layer retransmission: no log packet is missing, they only come later.
    stamps = figures["log_stamps"]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert len(stamps) > 50 and max(gaps) <= 40 and sum(gaps) / len(gaps) == pytest.approx(20, abs=2)


def test_end_to_end_loss_is_recovered_by_cflibs_resends(tmp_path):
    with running_sim(udp=False) as sim:
        uri = sim.service.simlink_uris["target"]
        link = CflibLink(uri, cache_dir=tmp_path)
        link.open(5.0)
        try:
            # A radio without safelink: packets vanish, cflib resends what it expects an answer to.
            cflib_driver.set_faults(uri, LinkFaults(loss=0.1, arq=False, seed=1))
            assert link._cf.link.needs_resending
            for value in range(0x80, 0x90):
                link.set_param("led.bitmask", value, timeout_s=3.0)
                assert sim.world.led_bitmask == value
        finally:
            link.close()


def test_a_radio_out_of_range_is_a_lost_connection(tmp_path):
    init_cflib()
    with running_sim(udp=False) as sim:
        uri = sim.service.simlink_uris["target"]
        lost = threading.Event()
        cf = Crazyflie(rw_cache=str(tmp_path))
        cf.connection_lost.add_callback(lambda uri, message: lost.set() if "Too many packets lost" in message else None)
        scf = SyncCrazyflie(uri, cf=cf)
        run_with_deadline(scf.open_link, 5)
        cflib_driver.set_faults(uri, LinkFaults(loss=1.0))
        assert lost.wait(3.0)
        scf.close_link()


def test_stopping_the_simulator_loses_the_connection(tmp_path):
    init_cflib()
    with running_sim(udp=False) as sim:
        cf = Crazyflie(rw_cache=str(tmp_path))
        lost = threading.Event()
        cf.connection_lost.add_callback(lambda uri, message: lost.set())
        scf = SyncCrazyflie(sim.service.simlink_uris["target"], cf=cf)
        run_with_deadline(scf.open_link, 5)
        sim.service.close()
        assert lost.wait(2.0)
        assert wait_until(lambda: not scf.is_link_open(), 2.0)


def test_cflib_link_on_an_unknown_simulated_name_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no simulated Crazyflie named 'ghost'"):
        CflibLink("simlink://ghost", cache_dir=tmp_path).open(3.0)


@pytest.mark.slow
def test_cflibs_own_reset_estimator_converges(tmp_path):
    # cflib's helper logs the variances every 500 ms and wants 10 calm samples: at least 5 s.
    from cflib.utils.reset_estimator import reset_estimator

    init_cflib()
    with (
        running_sim(udp=False, roles=("target",)) as sim,
        SyncCrazyflie(sim.service.simlink_uris["target"], cf=Crazyflie(rw_cache=str(tmp_path))) as scf,
    ):
        scf.wait_for_params()
        run_with_deadline(lambda: reset_estimator(scf), 15)
