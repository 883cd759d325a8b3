"""`cfkit console`: the GAP8's UART bytes told apart, and read with pyserial off the simulator's pseudo-terminal."""

import threading

from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.cli import main
from cfkit.deploy.console import ConsoleParser, read_console
from cfkit.deploy.message import ResultMessage, encode
from cfkit.io.recording import TOPIC_GAP8_CONSOLE, TOPIC_GAP8_RESULT
from cfkit.io.recording_reader import Recording
from cfkit.sim.onboard import REPORT_EVERY, Gap8App
from cfkit.sim.pty_port import PtyPort

MESSAGES = st.builds(ResultMessage, st.integers(0, 2**32 - 1), st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1),
                     st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1))
TEXT = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), min_size=1, max_size=60)
NOISE = st.binary(min_size=1, max_size=30).map(lambda b: bytes(x % 0x09 for x in b) + b"\n")  # control bytes


@given(st.lists(st.one_of(MESSAGES, TEXT, NOISE), max_size=20), st.integers(1, 40))
@settings(max_examples=200, deadline=None, derandomize=True)
def test_messages_and_lines_come_out_in_order_and_noise_is_counted(items, chunk):
    stream = b"".join(encode(i) if isinstance(i, ResultMessage) else i.encode() + b"\n" if isinstance(i, str) else i
                      for i in items)
    parser = ConsoleParser()
    out = []
    for start in range(0, len(stream), chunk):
        out += parser.feed(stream[start : start + chunk])
    assert out == [i for i in items if not isinstance(i, bytes)]
    assert parser.malformed_bytes == sum(len(i) - 1 for i in items if isinstance(i, bytes))


@given(st.binary(max_size=200))
@settings(max_examples=200, deadline=None, derandomize=True)
def test_after_any_garbage_the_parser_resynchronises_on_the_next_messages(garbage):
    parser = ConsoleParser()
    parser.feed(garbage)
    message = ResultMessage(7, 100, 200, 300, 400)
    assert message in parser.feed(encode(message) * 2)


def test_a_line_too_long_to_be_printf_is_dropped_and_counted():
    parser = ConsoleParser()
    assert parser.feed(b"x" * 2000 + b"\nok\n") == ["ok"]
    assert parser.malformed_bytes == 2000


def test_the_console_reads_the_simulated_gap8_uart_with_pyserial_and_logs_to_mcap(tmp_path):
    uart = PtyPort()
    started = threading.Event()

    def infer(frame, frame_id: int) -> bytes:
        return encode(ResultMessage(frame_id, 16 * 160, 16 * 150, 60000, 50000))

    def send(message: bytes) -> None:
        if started.is_set() and message[2] % 7 == 0:  # now and then a false start and noise before a message
            uart.write(b"\xcf\x01garbage!\x00\x07")
        uart.write(message)

    seen: list = []

    def on_event(event) -> None:
        seen.append(event)
        started.set()  # the console reads: from here on every frame must arrive
        if sum(isinstance(e, str) for e in seen) >= 1 and len(seen) > 20:
            stop.set()

    stop = threading.Event()
    app = Gap8App(infer, lambda: None, send, fps=100.0, console=lambda line: uart.write(line.encode()))
    out = tmp_path / "gap8.mcap"
    try:
        app.start()
        summary = read_console(uart.path, out=out, on_event=on_event, stop=stop, seconds=20.0)
    finally:
        app.stop()
        uart.close()
    assert stop.is_set(), "no console line within 20 s"
    assert summary.bad_crc > 0 and summary.malformed_bytes > 0
    recording = Recording(out)
    results = [m.decode() for m in recording.messages(TOPIC_GAP8_RESULT)]
    ids = [r.frame_id for r in results]
    assert ids == list(range(ids[0], ids[0] + len(ids)))  # none lost to the noise
    assert results[0].u == 160.0 and abs(results[0].confidence - 50000 / 65535) < 1e-6
    lines = [m.decode() for m in recording.messages(TOPIC_GAP8_CONSOLE)]
    assert lines[0].message.startswith(f"cfkit: {REPORT_EVERY} frames, ") and lines[0].name == "gap8"
    counts = recording.metadata()["cfkit.console"]
    assert int(counts["messages"]) == len(ids) and int(counts["bad_crc"]) == summary.bad_crc


def test_a_port_that_does_not_open_is_one_line_and_exit_code_2(tmp_path, capsys):
    assert main(["console", str(tmp_path / "ttyNONE"), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "cannot open the serial port" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()


def test_a_port_that_goes_away_is_a_lost_link_and_the_file_is_finished(tmp_path):
    import pytest

    from cfkit.errors import LinkLost

    uart = PtyPort()
    out = tmp_path / "gap8.mcap"
    message = ResultMessage(3, 16 * 100, 16 * 120, 30000, 40000)

    seen = threading.Event()

    def on_event(event) -> None:
        seen.set()
        uart.close()  # the adapter pulled out, right after the first message

    def send_until_seen() -> None:  # pyserial flushes what came before it opened the port: send until read
        while not seen.wait(0.05):
            uart.write(encode(message))

    sender = threading.Thread(target=send_until_seen, daemon=True)
    sender.start()
    try:
        with pytest.raises(LinkLost, match="GAP8 console"):
            read_console(uart.path, out=out, on_event=on_event, seconds=20.0)
    finally:
        seen.set()
        sender.join()
    recording = Recording(out)
    assert recording.clean
    assert {m.decode().frame_id for m in recording.messages(TOPIC_GAP8_RESULT)} == {3}
