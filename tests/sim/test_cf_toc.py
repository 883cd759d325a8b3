import struct

import pytest
from cflib.crazyflie.log import LogTocElement
from cflib.crazyflie.param import ParamTocElement

from cfkit.sim.cf_toc import LogVar, ParamVar, Toc
from cfkit.sim.crazyflie import SimCrazyflie
from cfkit.sim.crtp import LOG_FLOAT, LOG_UINT16, PARAM_FLOAT, PARAM_UINT8
from cfkit.sim.world import SimWorld


def zero():
    return 0.0


def test_crc_changes_with_any_change_of_the_toc():
    base = [LogVar("a", "x", LOG_FLOAT, zero), LogVar("a", "y", LOG_FLOAT, zero)]
    crc = Toc(base).crc
    assert Toc(base[:1]).crc != crc  # an entry less
    assert Toc([base[1], base[0]]).crc != crc  # order (ids) changed
    assert Toc([base[0], LogVar("a", "y", LOG_UINT16, zero)]).crc != crc  # a type changed
    assert Toc([base[0], LogVar("a", "z", LOG_FLOAT, zero)]).crc != crc  # a name changed
    assert Toc(list(base)).crc == crc  # and it is a pure function of the content


def test_log_and_param_tocs_of_the_simulated_crazyflie_differ():
    cf = SimCrazyflie(SimWorld(flying=False))
    assert cf.log_toc.crc != cf.param_toc.crc


def test_entries_decode_with_cflibs_own_toc_classes():
    cf = SimCrazyflie(SimWorld(flying=False))
    for ident, var in enumerate(cf.log_toc.entries):
        element = LogTocElement(ident, cf.log_toc.item(ident))
        assert (element.group, element.name) == (var.group, var.name)
        assert struct.calcsize(element.pytype) >= 1
    for ident, par in enumerate(cf.param_toc.entries):
        element = ParamTocElement(ident, cf.param_toc.item(ident))
        assert (element.group, element.name) == (par.group, par.name)
        assert struct.calcsize(element.pytype) == struct.calcsize(par.fmt)
        assert (element.access == ParamTocElement.RO_ACCESS) == par.readonly
        assert element.is_extended() == par.persistent


def test_the_variables_cfkit_needs_are_there():
    cf = SimCrazyflie(SimWorld(flying=False))
    logs = {v.full_name for v in cf.log_toc.entries}
    params = {p.full_name for p in cf.param_toc.entries}
    assert {
        "stateEstimate.x",
        "stateEstimate.y",
        "stateEstimate.z",
        "stateEstimate.yaw",
        "stateEstimate.vx",
        "stateEstimate.vy",
        "stateEstimate.vz",
        "stabilizer.roll",
        "stabilizer.pitch",
        "stabilizer.yaw",
        "pm.vbat",
        "supervisor.info",
        "kalman.varPX",
        "kalman.varPY",
        "kalman.varPZ",
        "kalman.stateX",
    } <= logs
    assert {
        "led.bitmask",
        "stabilizer.estimator",
        "stabilizer.controller",
        "stabilizer.stop",
        "kalman.resetEstimation",
        "commander.enHighLevel",
        "hlCommander.groupmask",
        "locSrv.extPosStdDev",
        "locSrv.extQuatStdDev",
    } <= params


def test_bad_tables_are_refused():
    with pytest.raises(ValueError, match="duplicate"):
        Toc([ParamVar("a", "b", PARAM_UINT8, 0), ParamVar("a", "b", PARAM_FLOAT, 0)])
    with pytest.raises(ValueError, match="longer"):
        Toc([ParamVar("averyveryverylonggroup", "name", PARAM_UINT8, 0)])
    with pytest.raises(ValueError, match="type"):
        Toc([LogVar("a", "b", 0x0F, zero)])
