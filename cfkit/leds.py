"""The Crazyflie 2.1's LEDs and the `led.bitmask` parameter, exactly as the firmware reads it.

`led.bitmask` (uint8, `src/drivers/src/led.c`): bit 7 enables the override (clear: the firmware's LED
sequencer is back in control), bits 0-5 switch BLUE_L, GREEN_L, RED_L, GREEN_R, RED_R and BLUE_NRF
(the right-hand blue LED, set through syslink), bit 6 is unused.

cfkit speaks of four LED *positions* at the arm ends, in the order front-left, front-right, back-left,
back-right. The front ones are red+green pairs, the back ones blue.
"""

from __future__ import annotations

from enum import IntFlag

LED_COUNT = 4
LED_NAMES = ("front_left", "front_right", "back_left", "back_right")


class LedBit(IntFlag):
    """Bits of `led.bitmask`."""

    BLUE_L = 1 << 0
    GREEN_L = 1 << 1
    RED_L = 1 << 2
    GREEN_R = 1 << 3
    RED_R = 1 << 4
    BLUE_NRF = 1 << 5
    OVERRIDE = 1 << 7


# Which bits light each LED position.
POSITION_BITS = (
    LedBit.GREEN_L | LedBit.RED_L,
    LedBit.GREEN_R | LedBit.RED_R,
    LedBit.BLUE_L,
    LedBit.BLUE_NRF,
)

ALL_ON = int(LedBit.OVERRIDE | POSITION_BITS[0] | POSITION_BITS[1] | POSITION_BITS[2] | POSITION_BITS[3])
ALL_OFF = int(LedBit.OVERRIDE)

# With the override off the sequencer shows the blue power LEDs and keeps the front ones dark
# (they only blink for status events), which is what a hovering Crazyflie 2.1 looks like.
SEQUENCER_STATE = (False, False, True, True)


def led_states(bitmask: int) -> tuple[bool, bool, bool, bool]:
    """On/off of the four LED positions for a `led.bitmask` value."""
    if not 0 <= int(bitmask) <= 0xFF:
        raise ValueError(f"led.bitmask is a uint8, got {bitmask}")
    if not int(bitmask) & LedBit.OVERRIDE:
        return SEQUENCER_STATE
    return tuple(bool(int(bitmask) & bits) for bits in POSITION_BITS)  # type: ignore[return-value]


def bitmask_for(states: tuple[bool, bool, bool, bool] | list[bool]) -> int:
    """The `led.bitmask` value (override enabled) that lights the given LED positions."""
    if len(states) != LED_COUNT:
        raise ValueError(f"need {LED_COUNT} LED states, got {len(states)}")
    mask = int(LedBit.OVERRIDE)
    for on, bits in zip(states, POSITION_BITS, strict=True):
        if on:
            mask |= int(bits)
    return mask


def shared_state(bitmask: int) -> int:
    """The paper's LED label for a bitmask: 1 all on, 0 all off, -1 mixed (no single label)."""
    states = led_states(bitmask)
    if all(states):
        return 1
    if not any(states):
        return 0
    return -1
