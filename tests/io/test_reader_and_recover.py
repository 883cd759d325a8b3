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
