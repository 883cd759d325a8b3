import json
import shutil

import numpy as np
import pytest

from cfkit.cli import main
from cfkit.dataset.build import GROUND_TRUTH_P99_PX, build_dataset
from cfkit.dataset.format import SPLIT_CODES, open_dataset
from cfkit.dataset.labels import Poses, interpolate, read_sequence
from cfkit.dataset.recipe import SplitConfig, load_recipe
from cfkit.dataset.torch_dataset import FrameDataset
from cfkit.errors import ConfigError, InputError, OutputExists
from cfkit.files import exclusive_lock
from cfkit.geometry import quat_from_euler, quat_to_euler
from tests.dataset.conftest import rewrite


@pytest.fixture(scope="module")
def dataset(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "sim"
    build_dataset([recordings], SplitConfig(name="sim", labeled=60, seed=1), out)
    return open_dataset(out)


def test_interpolation_is_linear_in_position_and_slerp_in_orientation():
    times = np.array([0, 10_000_000, 20_000_000, 60_000_000])
    poses = Poses(times, np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]]),
                  quat_from_euler(np.zeros(4), np.zeros(4), np.array([0.0, 0.2, 0.4, 0.6])))
    p, q, ok = interpolate(poses, np.array([5_000_000, 10_000_000, 40_000_000, -1, 70_000_000]), 25_000_000)
    np.testing.assert_allclose(p[:2, 0], [0.5, 1.0])
    np.testing.assert_allclose(quat_to_euler(q[:2])[:, 2], [0.1, 0.2], atol=1e-12)
    assert ok.tolist() == [True, True, False, False, False]  # a 40 ms gap, before the first, after the last


def test_labels_equal_the_simulator_ground_truth(dataset):
    check = dataset.manifest["ground_truth_check"]
    assert check["median_error_px"] < 0.5 and check["worst_p99_error_px"] < GROUND_TRUTH_P99_PX
    assert check["min_led_agreement"] > 0.99
    assert all(c["frames"] > 50 for c in check["per_file"])


def test_partition_is_by_sequence_with_the_requested_counts(dataset):
    split, sequence = dataset.labels["split"], dataset.labels["sequence"]
    by_split = {name: set(sequence[split == code].tolist()) for name, code in SPLIT_CODES.items()}
    assert not (by_split["Q"] & (by_split["T_l"] | by_split["T_u"]))  # no test sequence in training
    assert len(by_split["Q"]) == 2  # half of four
    assert (split == 0).sum() == 60 and dataset.labels["visible"][split == 0].all()
    assert dataset.manifest["counts"]["T_l"]["frames"] == 60
    assert len(dataset.images) == dataset.manifest["frames"] == len(split)
    assert np.isfinite(dataset.labels["u"][split == 1]).all()  # T_u keeps its position labels (for UB)
    for source in dataset.manifest["sources"]:
        assert len(source["sha256"]) == 64


def test_sequences_named_in_train_sequences_stay_out_of_the_test_set(recordings, dataset, tmp_path):
    sources = dataset.manifest["sources"]
    ids = [source["sequence_id"] for source in sources]
    held_out = dataset.manifest["counts"]["Q"]["sequences"]
    # Without pins, Q is the seed's draw of the sequences, as before train_sequences existed.
    assert held_out == sorted(np.random.default_rng(1).permutation(len(sources))[:2].tolist())
    pinned = ids[held_out[0]]
    config = SplitConfig(name="sim", labeled=60, seed=1, train_sequences=[pinned])
    result = open_dataset(build_dataset([recordings], config, tmp_path / "pinned").path)
    test = result.manifest["counts"]["Q"]["sequences"]
    assert len(test) == 2 and held_out[0] not in test and held_out[1] in test  # the next in the same draw instead
    assert held_out[0] in result.manifest["counts"]["T_u"]["sequences"]
    assert result.manifest["recipe"]["train_sequences"] == [pinned]
    labelled = []  # both errors come before any recording is labelled
    with pytest.raises(ConfigError, match="train_sequences names nowhere, which no recording is"):
        build_dataset([recordings], SplitConfig(labeled=60, train_sequences=["nowhere"]), tmp_path / "unknown",
                      on_progress=lambda done, total: labelled.append(done))
    with pytest.raises(ConfigError, match="none is left for the test set"):
        build_dataset([recordings], SplitConfig(labeled=60, train_sequences=ids), tmp_path / "all",
                      on_progress=lambda done, total: labelled.append(done))
    assert labelled == []
    assert not (tmp_path / "unknown").exists() and not (tmp_path / "all").exists()


def test_a_held_out_room_is_the_whole_test_set_and_nothing_of_it_trains(capsys, recordings, tmp_path):
    # The four recordings rotate over the three rooms: mocap-lab, office, warehouse, mocap-lab.
    out = tmp_path / "office"
    assert main(["split", str(recordings), "--labeled", "60", "--seed", "1", "--test-environment", "office",
                 "--out", str(out)]) == 0
    assert "Q holds every sequence of the room office" in capsys.readouterr().out
    held_out = open_dataset(out)
    rooms = [source["environment"] for source in held_out.manifest["sources"]]
    assert rooms == ["mocap-lab", "office", "warehouse", "mocap-lab"]
    counts = held_out.manifest["counts"]
    assert counts["Q"]["sequences"] == [1] and counts["T_u"]["sequences"] == [0, 2, 3]
    assert counts["T_l"]["frames"] == 60 and set(counts["T_l"]["sequences"]) <= {0, 2, 3}
    assert held_out.manifest["recipe"]["test_environment"] == "office"
    two = build_dataset([recordings], SplitConfig(labeled=60, seed=1, test_environment="mocap-lab"), tmp_path / "lab")
    assert two.manifest["counts"]["Q"]["sequences"] == [0, 3]  # every sequence of the room, not a fraction
    labelled = []  # the errors come before any recording is labelled
    with pytest.raises(ConfigError, match=r"^test_environment 'ofice' is no room of these recordings \(rooms "
                                          r"present: mocap-lab, office, warehouse\)$"):
        build_dataset([recordings], SplitConfig(labeled=60, test_environment="ofice"), tmp_path / "typo",
                      on_progress=lambda done, total: labelled.append(done))
    with pytest.raises(ConfigError, match="pins seq-0001 to training, but it is in the held-out room office"):
        build_dataset([recordings], SplitConfig(labeled=60, test_environment="office", train_sequences=["seq-0001"]),
                      tmp_path / "pinned", on_progress=lambda done, total: labelled.append(done))
    assert labelled == [] and not (tmp_path / "typo").exists()
    with pytest.raises(ConfigError, match="test_environment must be a room's name or null"):
        SplitConfig(test_environment="")


def test_same_inputs_and_seed_same_dataset(recordings, dataset, tmp_path):
    again = build_dataset([recordings], SplitConfig(name="sim", labeled=60, seed=1), tmp_path / "again")
    other = build_dataset([recordings], SplitConfig(name="sim", labeled=60, seed=2), tmp_path / "other")
    b = open_dataset(again.path)
    np.testing.assert_array_equal(b.images, dataset.images)
    for key, value in dataset.labels.items():
        np.testing.assert_array_equal(b.labels[key], value)
    assert not np.array_equal(open_dataset(other.path).labels["split"], dataset.labels["split"])


def test_resizing_scales_calibration_and_labels(recordings, dataset, tmp_path):
    small = open_dataset(build_dataset([recordings], SplitConfig(name="s", labeled=60, seed=1, size=160),
                                       tmp_path / "small").path)
    assert small.images.shape[1:] == (160, 160) and small.calibration.fx == 92.0
    np.testing.assert_allclose(small.labels["u"], (dataset.labels["u"] + 0.5) / 2 - 0.5, atol=1e-3)


def test_frames_in_a_mocap_gap_are_excluded_and_reported(recordings, tmp_path):
    files = sorted(recordings.glob("*.mcap"))
    start = read_sequence(files[0]).capture_ns[0]
    gap = (start + 2_000_000_000, start + 3_000_000_000)  # one second without target poses
    source = tmp_path / "in"
    source.mkdir()
    dropped = rewrite(files[0], source / files[0].name,
                      lambda topic, t: not (topic == "/mocap/target/pose" and gap[0] <= t < gap[1]))
    assert dropped > 90
    for f in files[1:]:
        shutil.copy(f, source / f.name)
    result = build_dataset([source], SplitConfig(labeled=20), tmp_path / "ds")
    excluded = result.manifest["excluded"][str((source / files[0].name).resolve())]
    assert 13 <= excluded["mocap gap"] <= 17  # about one second of frames at 15 fps
    ds = open_dataset(result.path)
    times = ds.labels["timestamp"][ds.labels["sequence"] == 0]
    assert not ((times > gap[0] + 60_000_000) & (times < gap[1] - 60_000_000)).any()


def test_torch_dataset_is_memory_mapped(dataset):
    frames = FrameDataset(dataset, splits=("T_l",))
    assert len(frames) == 60
    item = frames[3]
    assert item["image"].shape == (1, 320, 320) and 0.0 <= float(item["image"].min()) <= float(item["image"].max()) <= 1
    assert isinstance(dataset.images, np.memmap)
    row = int(item["index"])
    assert float(item["u"]) == pytest.approx(float(dataset.labels["u"][row]))


def test_summary_and_info_print_the_counts(capsys, dataset):
    assert main(["split", "--summary", str(dataset.path)]) == 0
    out = capsys.readouterr().out
    assert "T_l" in out and "60 frames" in out and "ground truth" in out
    assert main(["info", str(dataset.path)]) == 0
    assert "T_u" in capsys.readouterr().out


def test_split_prints_what_it_built_not_the_recipes_description(capsys, recordings, tmp_path):
    code = main(["split", str(recordings), "--recipe", "datasets/sim-mini.yaml", "--labeled", "60", "--out",
                 str(tmp_path / "ds")])
    out = capsys.readouterr().out
    assert code == 0
    assert "24 sequences" not in out and "1000 labelled" not in out  # the recipe's description
    assert "4 sequences" in out and "T_l      60 frames" in out


def test_labels_that_stray_from_the_ground_truth_are_warned_about(recordings, tmp_path, caplog):
    # Motion capture at 25 Hz instead of 100: frames between samples carry four times the interpolation gap.
    slow = tmp_path / "slow"
    slow.mkdir()
    for path in sorted(recordings.glob("*.mcap"))[:2]:
        rewrite(path, slow / path.name, lambda topic, t: not (topic.startswith("/mocap") and (t // 10_000_000) % 4))
    with caplog.at_level("WARNING", logger="cfkit.dataset.build"):
        result = build_dataset([slow], SplitConfig(name="slow", labeled=20, seed=1), tmp_path / "ds")
    worst = result.manifest["ground_truth_check"]["worst_p99_error_px"]
    assert worst > GROUND_TRUTH_P99_PX
    warned = [r.getMessage() for r in caplog.records if "simulator's ground truth" in r.getMessage()]
    assert warned and all(f"expected below {GROUND_TRUTH_P99_PX:g} px" in line for line in warned)


def run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_bad_inputs_one_line_errors(capsys, recordings, tmp_path):
    files = sorted(recordings.glob("*.mcap"))
    cases = []
    no_led = tmp_path / "no-led"
    no_led.mkdir()
    rewrite(files[0], no_led / "a.mcap", lambda topic, t: topic != "/target/led")
    shutil.copy(files[1], no_led / "b.mcap")
    cases.append(([no_led, "--out", tmp_path / "o1"], "missing topic /target/led"))
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "a.mcap").write_bytes(b"definitely not mcap")
    shutil.copy(files[1], corrupt / "b.mcap")
    cases.append(([corrupt, "--out", tmp_path / "o2"], "not an MCAP file"))
    recipe = tmp_path / "bad.yaml"
    recipe.write_text("name: x\nlabled: 10\n")
    cases.append(([recordings, "--recipe", recipe, "--out", tmp_path / "o3"], "did you mean labeled"))
    latin1 = tmp_path / "latin1.yaml"
    latin1.write_bytes("name: caf\u00e9\n".encode("latin-1"))  # UnicodeDecodeError before
    cases.append(([recordings, "--recipe", latin1, "--out", tmp_path / "o3"], "not UTF-8 text (byte 9)"))
    typed = tmp_path / "typed.yaml"
    typed.write_text("name: x\nvisible_range_m: [0.1, 1.0e+999]\n")  # inf: accepted before
    cases.append(([recordings, "--recipe", typed, "--out", tmp_path / "o3"], "visible_range_m must be two"))
    cases.append(([recordings, "--labeled", 100000, "--out", tmp_path / "o4"], "lower --labeled"))
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    cases.append(([recordings, "--out", existing], "already exists"))
    cases.append(([files[0], "--out", tmp_path / "o5"], "at least 2 recordings"))
    cases.append(([tmp_path / "nothing-here", "--out", tmp_path / "o6"], "no such file"))
    for args, message in cases:
        code, _, err = run(capsys, "split", *args)
        assert code != 0, args
        assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
    assert (existing / "keep.txt").read_text() == "mine"
    assert not list(tmp_path.glob("*.partial"))


def test_a_second_split_into_the_same_directory_fails_at_once(capsys, recordings, dataset, tmp_path):
    out = tmp_path / "data"
    with exclusive_lock(out):  # as a first `cfkit split --out data` holds it, in this or another process
        code, _, err = run(capsys, "split", recordings, "--out", out, "--force")
    assert code == 2 and len(err.strip().splitlines()) == 1 and f"{out}: another process (pid " in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written, not even a .partial directory


def test_different_image_sizes_are_refused(recordings, tmp_path):
    from cfkit.flight.session import SequenceRecorder
    from cfkit.geometry import CameraCalibration, camera_extrinsics
    from cfkit.io.recording import RecordingWriter, SequenceMetadata

    small = tmp_path / "small.mcap"
    meta = SequenceMetadata("s", "normal", "on", 0, True, CameraCalibration.aideck(160), camera_extrinsics())
    with RecordingWriter(small, meta) as writer:
        recorder = SequenceRecorder(writer)
        recorder.camera_setup(CameraCalibration.aideck(160), camera_extrinsics(), 1)
        recorder.led(0xBF, 1)
        for body in ("target", "observer"):
            recorder.pose(body, np.zeros(3), np.array([0, 0, 0, 1.0]), 1, 1)
        recorder.frame(np.zeros((160, 160), np.uint8), 0, 1, 1)
    with pytest.raises(InputError, match="one image size"):
        build_dataset([sorted(recordings.glob("*.mcap"))[0], small], SplitConfig(labeled=1), tmp_path / "ds")


def test_truncated_recording_is_used_up_to_its_break(recordings, tmp_path, caplog):
    files = sorted(recordings.glob("*.mcap"))
    source = tmp_path / "in"
    source.mkdir()
    data = files[0].read_bytes()
    (source / "cut.mcap").write_bytes(data[: len(data) // 2])
    shutil.copy(files[1], source / "b.mcap")
    with caplog.at_level("WARNING"):
        result = build_dataset([source], SplitConfig(labeled=10), tmp_path / "ds")
    assert "cut off" in caplog.text
    truncated = [s for s in result.manifest["sources"] if s["truncated"]]
    assert len(truncated) == 1 and 0 < truncated[0]["kept"] < 121


def test_recipes_in_the_repository_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "datasets"
    recipes = sorted(root.glob("*.yaml"))
    assert {p.stem for p in recipes} >= {"nano2nano", "sim-mini"}
    for path in recipes:
        config = load_recipe(path)
        assert (root / f"{path.stem}.md").is_file()  # every recipe has its dataset card
        assert config.name == path.stem
    assert load_recipe(root / "nano2nano.yaml").labeled == 1000
    assert load_recipe(root / "nano2nano.yaml").test_fraction == 0.5


def test_split_config_validation():
    with pytest.raises(ConfigError):
        SplitConfig(test_fraction=1.0)
    with pytest.raises(ConfigError):
        SplitConfig(size=100)
    with pytest.raises(ConfigError, match="list of sequence ids"):
        SplitConfig(train_sequences="flight")
    with pytest.raises(OutputExists):
        build_dataset(["."], SplitConfig(), __import__("pathlib").Path("."))
    assert json.dumps(SplitConfig().to_dict())
