import pytest

from cfkit.leds import ALL_OFF, ALL_ON, LedBit, bitmask_for, led_states, shared_state


def test_bitmask_values_follow_the_firmware():
    assert ALL_OFF == 0x80
    assert ALL_ON == 0xBF  # override + the six LED bits
    assert led_states(0x81) == (False, False, True, False)  # BLUE_L is the back-left LED
    assert led_states(0x80 | LedBit.RED_R) == (False, True, False, False)
    assert led_states(0x80 | LedBit.BLUE_NRF) == (False, False, False, True)


def test_override_bit_clear_hands_back_to_the_sequencer():
    assert led_states(0x3F) == (False, False, True, True)


def test_round_trip_and_shared_label():
    for states in [(True,) * 4, (False,) * 4, (True, False, True, False)]:
        assert led_states(bitmask_for(states)) == states
    assert shared_state(ALL_ON) == 1 and shared_state(ALL_OFF) == 0 and shared_state(0x81) == -1
    with pytest.raises(ValueError):
        led_states(256)
