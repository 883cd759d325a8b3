import math

import pytest

from cfkit.angles import wrap_angle
from cfkit.errors import ConfigError
from cfkit.exposure import EXPOSURE_NAMES, EXPOSURES, exposure_index


@pytest.mark.parametrize("angle, wrapped", [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi),
                                            (3 * math.pi / 2, -math.pi / 2), (-7 * math.pi / 2, math.pi / 2)])
def test_wrap_angle_lands_in_minus_pi_to_pi(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped)
    assert -math.pi <= wrap_angle(angle) < math.pi


def test_exposures_are_named_and_indexed_one_way():
    assert EXPOSURE_NAMES == tuple(e.name for e in EXPOSURES) == ("dark", "normal", "bright")
    assert exposure_index("bright") == exposure_index(2) == exposure_index(" 2 ") == 2
    assert [EXPOSURES[exposure_index(n)].name for n in EXPOSURE_NAMES] == list(EXPOSURE_NAMES)
    assert EXPOSURES[0].exposure_ms < EXPOSURES[1].exposure_ms < EXPOSURES[2].exposure_ms


@pytest.mark.parametrize("bad", ["3", "-1", "glare", ""])
def test_unknown_exposure_names_the_choices(bad):
    with pytest.raises(ConfigError, match="choose from dark, normal, bright"):
        exposure_index(bad)
