import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from cfkit.errors import InputError, OutputError
from cfkit.io.recording_reader import open_recording, recording_info, recover


def count_messages(path):
    return sum(1 for _ in open_recording(path).messages())


def test_clean_file_reads_through_its_index(generated):
    recording = open_recording(generated)
    assert recording.clean and recording.summary is not None
    total = count_messages(generated)
    assert total == sum(recording.summary.statistics.channel_message_counts.values())
    info = recording_info(generated)
    assert info.clean and info.frames == 61 and info.dropped_frames == 0 and info.late_frames == 0
    assert 5.9 < info.duration_s < 6.1
    assert info.metadata["cfkit.sequence"]["sequence_id"] == "seq-0000"


@pytest.mark.parametrize("fraction", [0.35, 0.61, 0.93, 0.9995])
def test_truncated_file_is_read_up_to_the_break_and_recovered(generated, tmp_path, fraction, caplog):
    data = generated.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    total = count_messages(generated)
    recording = open_recording(cut)
    assert recording.truncated
    with caplog.at_level("WARNING"):
        read = sum(1 for _ in recording.messages())
    assert "cut off" in caplog.text and str(cut) in caplog.text
    assert 0 < read <= total  # a cut inside the summary loses no message
    # Lost: what lies after the cut, plus at most the chunk in progress (the writer closes one every second;
    # the 6 s file holds about six).
    assert read >= total * fraction - 1.2 * total / 6
    assert recording.metadata()["cfkit.sequence"]["seed"] == "3"
    repaired = tmp_path / "repaired.mcap"
    result = recover(cut, repaired)
    assert result.saved == read and result.cut_off and not result.complete
    again = open_recording(repaired)
    assert again.clean and count_messages(repaired) == read
    assert again.metadata()["cfkit.sequence"]["seed"] == "3"


def test_recover_of_a_clean_file_keeps_everything(generated, tmp_path):
    result = recover(generated, tmp_path / "copy.mcap")
    assert result.complete and result.saved == count_messages(generated)
    with pytest.raises(OutputError, match="already exists"):
        recover(generated, tmp_path / "copy.mcap")


def test_not_mcap_and_empty_files_fail_clearly(tmp_path):
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello, not a recording")
    with pytest.raises(InputError, match="empty file"):
        open_recording(tmp_path / "empty.mcap")
    with pytest.raises(InputError, match="not an MCAP file"):
        open_recording(tmp_path / "text.mcap")
    with pytest.raises(InputError, match="no such file"):
        open_recording(tmp_path / "missing.mcap")


RECORDER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from cfkit.geometry import CameraCalibration, camera_extrinsics
    from cfkit.io.recording import RecordingWriter, SequenceMetadata, image_message
    meta = SequenceMetadata("crash", "normal", "toggle", 0, True, CameraCalibration.aideck(), camera_extrinsics())
    frame = np.zeros((320, 320), np.uint8)
    with RecordingWriter(sys.argv[1], meta) as writer:
        for i in range(100000):
            now = time.time_ns()
            writer.write("/observer/camera/image", image_message(frame, now), now, now, i)
            print(i, now, flush=True)
            time.sleep(1 / 30)
""")


def test_sigkill_mid_recording_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    process = subprocess.Popen([sys.executable, "-c", RECORDER, str(path)], stdout=subprocess.PIPE, text=True)
    lines = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # record about 2.5 s of frames, then kill -9
        lines.append(process.stdout.readline().split())
        if len(lines) > 2 and int(lines[-1][1]) - int(lines[1][1]) > 2.5e9:
            break
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=10)
    last_written_ns = int(lines[-1][1])
    recording = open_recording(path)
    assert recording.truncated
    times = [m.log_time_ns for m in recording.messages()]
    assert len(times) > 30
    assert last_written_ns - times[-1] <= 1.0e9 + 5e7  # at most the last second (plus one frame) is lost


FULL_DISK = textwrap.dedent("""
    import resource, signal, sys
    import numpy as np
    from cfkit.errors import OutputError
    from cfkit.geometry import CameraCalibration, camera_extrinsics
    from cfkit.io.recording import RecordingWriter, SequenceMetadata, image_message
    # The kernel refuses writes past 3 MB (EFBIG), as a full disk refuses them (ENOSPC).
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (3_000_000, 3_000_000))
    meta = SequenceMetadata("full", "normal", "toggle", 0, True, CameraCalibration.aideck(), camera_extrinsics())
    rng = np.random.default_rng(0)
    written = 0
    try:
        with RecordingWriter(sys.argv[1], meta, fsync=False) as writer:
            for i in range(1000):
                t = 1_000_000_000 + i * 50_000_000  # 20 fps of log time
                frame = rng.integers(0, 255, (320, 320), dtype=np.uint8)  # incompressible
                writer.write("/observer/camera/image", image_message(frame, t), t, t, i)
                written = i
    except OutputError as exc:
        print("ERROR", written, exc)
""")


def test_a_full_disk_is_a_clear_error_and_keeps_what_was_flushed(tmp_path):
    path = tmp_path / "full.mcap"
    done = subprocess.run([sys.executable, "-c", FULL_DISK, str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    status, written, message = done.stdout.split(" ", 2)
    assert status == "ERROR" and "cfkit recover" in message and str(path) in message
    recording = open_recording(path)
    frames = [m.sequence for m in recording.messages()]
    assert recording.truncated and frames == list(range(len(frames)))
    assert len(frames) >= int(written) - 20  # at most the last second (20 frames) is lost


def chunks(path):
    """The chunk indexes of a clean recording, in file order."""
    return sorted(open_recording(path).summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def damaged_copy(source, destination, at, mask=0x01):
    data = bytearray(source.read_bytes())
    data[at] ^= mask
    destination.write_bytes(data)
    return destination


@pytest.mark.parametrize("size", [8, 9, 17, 24, 36])
def test_a_file_cut_before_its_first_record_is_a_one_line_error(small_recording, tmp_path, size):
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(small_recording.read_bytes()[:size])  # the magic and part of the header record
    with pytest.raises(InputError, match=r"tiny.mcap: cut off or damaged before its first record \(\d+ bytes\)"):
        open_recording(tiny)
    with pytest.raises(InputError, match="nothing to read"):
        recover(tiny, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("command", [["info"], ["recover", "{out}"], ["track-report"], ["replay", "--save", "{out}"],
                                     ["split", "{real}", "{real}", "--out", "{out}"]], ids=lambda c: c[0])
def test_every_reader_command_ends_a_tiny_file_with_one_line(small_recording, tmp_path, capsys, command):
    from cfkit.cli import main

    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(small_recording.read_bytes()[:24])
    args = [command[0], str(tiny)] + [a.format(out=tmp_path / "out", real=small_recording) for a in command[1:]]
    code = main(args)
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]  # split's progress leaves a blank
    assert code == 2 and len(lines) == 1 and "before its first record" in lines[0] and str(tiny) in lines[0]


def test_a_chunk_claiming_a_terabyte_is_skipped_not_allocated(small_recording, tmp_path, caplog):
    from tests.io.memory import traced

    first = chunks(small_recording)[0]
    data = bytearray(small_recording.read_bytes())
    data[first.chunk_start_offset + 9 + 16:first.chunk_start_offset + 9 + 24] = (1 << 40).to_bytes(8, "little")
    for cut in (len(data), first.chunk_start_offset + first.chunk_length + 200):  # through the index; cut off
        path = tmp_path / f"huge-{cut}.mcap"
        path.write_bytes(data[:cut])
        info, peak = traced(recording_info, path)
        assert info.corrupt_chunks == 1 and peak < 16 << 20
        assert "claims 1099511627776 bytes uncompressed" in caplog.text


@pytest.mark.parametrize("cut_off", [False, True], ids=["indexed", "cut-off"])
@pytest.mark.parametrize("where", ["records", "crc"])
def test_a_flipped_byte_in_a_chunk_is_found_skipped_and_counted(small_recording, tmp_path, caplog, capsys, cut_off,
                                                                where):
    import zstandard
    from mcap.reader import make_reader
    from mcap.stream_reader import CRCValidationError

    from cfkit.cli import main

    total = count_messages(small_recording)
    second = chunks(small_recording)[1]
    at = second.chunk_start_offset + (second.chunk_length // 2 if where == "records" else 9 + 24)
    path = damaged_copy(small_recording, tmp_path / "flipped.mcap", at)
    # The mcap library agrees the chunk is bad (a flip in the compressed records may stop zstd before the CRC).
    with open(path, "rb") as f, pytest.raises((CRCValidationError, zstandard.ZstdError)):
        for _ in make_reader(f, validate_crcs=True).iter_messages():
            pass
    if cut_off:
        path.write_bytes(path.read_bytes()[:second.chunk_start_offset + second.chunk_length + 2000])
    info = recording_info(path)
    lost = info.messages_lost
    assert info.corrupt_chunks == 1 and info.clean != cut_off and 0 < lost < total
    assert f"skipped a corrupt chunk at byte {second.chunk_start_offset}" in caplog.text
    assert f"{lost} messages lost" in caplog.text
    if not cut_off:
        assert info.message_count + lost == total
    assert main(["info", str(path)]) == 0
    assert "1 corrupt chunk skipped" in capsys.readouterr().out
    result = recover(path, tmp_path / "repaired.mcap")
    assert result.saved == info.message_count and result.corrupt_chunks == 1 and not result.complete
    repaired = open_recording(tmp_path / "repaired.mcap")
    assert repaired.clean and count_messages(tmp_path / "repaired.mcap") == result.saved
    assert repaired.metadata()["cfkit.sequence"]["seed"] == "3"
    assert main(["recover", str(path), str(tmp_path / "again.mcap")]) == 0
    out = capsys.readouterr().out
    assert f"dropped 1 corrupt chunk, {lost} messages lost" in out and "complete" not in out


def test_a_summary_failing_its_crc_is_not_trusted(small_recording, tmp_path, caplog):
    last = chunks(small_recording)[-1]
    summary_start = last.chunk_start_offset + last.chunk_length + last.message_index_length + 9 + 4  # past DataEnd
    path = damaged_copy(small_recording, tmp_path / "summary.mcap", summary_start + 40)
    recording = open_recording(path)
    assert recording.truncated and "summary fails its CRC" in caplog.text
    assert count_messages(path) == count_messages(small_recording)  # every message is still read, record by record


RECOVER_TO_A_FULL_DISK = textwrap.dedent("""
    import resource, signal, sys
    from cfkit.errors import OutputError
    from cfkit.io.recording_reader import recover
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))  # the kernel refuses writes past 100 kB
    try:
        recover(sys.argv[1], sys.argv[2])
    except OutputError as exc:
        print("ERROR", exc)
""")


def test_recover_onto_a_full_disk_is_one_line_and_leaves_no_partial_copy(small_recording, tmp_path):
    destination = tmp_path / "repaired.mcap"
    done = subprocess.run([sys.executable, "-c", RECOVER_TO_A_FULL_DISK, str(small_recording), str(destination)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"ERROR cannot write {destination}: File too large (nothing written)")
    assert not destination.exists()
