"""The link quality from cflib's pings (`PingLedger`), in virtual time."""

import math
import struct

import pytest

from cfkit.io.link_quality import PingLedger


def ping(i: int) -> bytes:
    return struct.pack("<Bd", 0, 1000.0 + i / 10)  # as cflib builds them: header 0, the send time


def test_answered_pings_give_full_quality_and_the_latest_round_trip():
    ledger = PingLedger()
    assert math.isnan(ledger.figures(0.0).quality) and math.isnan(ledger.figures(0.0).latency_ms)
    for i in range(20):
        ledger.sent(ping(i), i / 10)
        ledger.answered(ping(i), i / 10 + 0.004, 0.004)
    figures = ledger.figures(2.0)
    assert (figures.quality, figures.sent, figures.lost) == (100.0, 20, 0)
    assert figures.latency_ms == pytest.approx(4.0)


def test_a_ping_unanswered_for_a_second_is_lost_and_the_quality_is_over_the_last_window():
    ledger = PingLedger(window=50, lost_after_s=1.0)
    for i in range(100):
        ledger.sent(ping(i), i / 10)
        if i % 10 != 0:  # one in ten never comes back
            ledger.answered(ping(i), i / 10 + 0.002, 0.002)
    assert ledger.figures(9.95).lost == 9  # the last unanswered one is not a second old yet
    figures = ledger.figures(11.0)
    assert (figures.sent, figures.lost, figures.quality) == (100, 10, 90.0)
    for i in range(100, 150):  # then a clean link: the window forgets the losses
        ledger.sent(ping(i), i / 10)
        ledger.answered(ping(i), i / 10 + 0.002, 0.002)
    assert ledger.figures(15.0).quality == 100.0 and ledger.figures(15.0).lost == 10


def test_an_answer_reported_before_its_ping_counts_as_answered():
    # cflib reports a packet sent after the driver sent it; on a fast link the echo can be handled first.
    ledger = PingLedger()
    ledger.answered(ping(0), 0.0, 0.0003)
    ledger.sent(ping(0), 0.0001)
    figures = ledger.figures(5.0)
    assert (figures.sent, figures.lost, figures.quality) == (1, 0, 100.0)


def test_an_echo_of_no_ping_is_dropped_and_counts_for_nothing():
    ledger = PingLedger()
    ledger.answered(ping(7), 0.0, 0.001)
    ledger.sent(ping(8), 2.0)  # the stray echo has expired by now
    ledger.sent(ping(7), 2.1)  # a ping with the same payload much later is still in flight
    figures = ledger.figures(2.5)
    assert (figures.sent, figures.lost) == (2, 0) and math.isnan(figures.quality)
