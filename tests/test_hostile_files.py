"""Hostile configuration files and stream lines: recipes and calibrations (YAML, JSON), a dataset's `manifest.json`, a
run's `config.json` and the simulated motion capture's lines. Whatever the bytes, each reader accepts them or raises
one `CfkitError` (the mocap line parser: its `MocapStreamError`, which the client turns into `LinkLost`) whose message
is one line; never another exception. Derandomized, so the suite is deterministic; the module runs in a few seconds.
"""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cfkit.dataset.format import open_dataset, summary_lines
from cfkit.dataset.recipe import load_recipe
from cfkit.deploy.export import check_architecture
from cfkit.errors import CfkitError
from cfkit.geometry.camera import CameraCalibration
from cfkit.io.mocap_stream import MocapStreamError, decode_frame, decode_hello, encode_frame, encode_hello
from cfkit.learn.config import TrainConfig
from cfkit.learn.model import LedPretextFCN
from cfkit.learn.run import load_trained, read_config, save_weights
from cfkit.learn.run_setup import begin_run
from cfkit.learn.run_setup import run_config as make_run_config

FUZZ = settings(derandomize=True, max_examples=120, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
SIZE = 16  # px: the smallest frame the network takes, so the run fixtures cost nothing

# JSON-ish values: what a hand-edited or corrupted file holds (huge integers, inf and NaN included).
SCALARS = (st.none() | st.booleans() | st.integers() | st.integers(min_value=10**300, max_value=10**400)
           | st.floats() | st.text(max_size=8))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)
NOT_UTF8 = [b"\xff\xfe\x00name: x", b"name: \xc3\x28\n"]
# Nested past Python's recursion limit, run once each (`@example`): PyYAML takes 0.2 s on 600 brackets (and
# 7 s on 60,000, superlinear), json a millisecond on 60,000.
DEEP_YAML = [b"[" * 600, b"- " * 2_000 + b"x"]
DEEP_JSON = [b"[" * 60_000, b'{"a":' * 60_000]


def deep(examples: list[bytes], name: str):
    """`@example` of each of `examples` as the test's argument `name`."""
    def decorate(test):
        for text in examples:
            test = example(**{name: text})(test)
        return test
    return decorate


def mutated(valid: dict) -> st.SearchStrategy[dict]:
    """`valid` with one entry (at the top, or one level down) replaced by any value, or removed."""
    paths = [(key,) for key in valid] + [(key, sub) for key, value in valid.items() if isinstance(value, dict)
                                        for sub in value]

    def apply(path: tuple[str, ...], value: object, remove: bool) -> dict:
        document = copy.deepcopy(valid)
        parent = document if len(path) == 1 else document[path[0]]
        if remove:
            del parent[path[-1]]
        else:
            parent[path[-1]] = value
        return document

    return st.builds(apply, st.sampled_from(paths), VALUES, st.booleans())


def documents(valid: dict, dump) -> st.SearchStrategy[bytes]:
    """File contents: `valid` mutated and dumped, any value dumped, raw text, raw bytes, truncations of `valid`."""
    whole = dump(valid)
    return st.one_of(
        mutated(valid).map(dump), VALUES.map(dump), st.text(max_size=60).map(str.encode), st.binary(max_size=60),
        st.integers(0, len(whole)).map(lambda n: whole[:n]), st.sampled_from(NOT_UTF8))


def json_dump(value: object) -> bytes:
    return json.dumps(value).encode()


def yaml_dump(value: object) -> bytes:
    return yaml.safe_dump(value).encode()


def accepted_or_one_line(call):
    """Run `call`; True if it accepted its input, False if it raised a one-line CfkitError (anything else fails)."""
    try:
        call()
    except CfkitError as exc:
        assert str(exc) and "\n" not in str(exc), repr(exc)
        return False
    return True


RECIPE = {"name": "lab", "description": "two drones", "test_fraction": 0.5, "labeled": 100, "size": 96, "seed": 0,
          "max_mocap_gap_s": 0.05, "led_guard_s": 0.15, "visible_range_m": [0.1, 3.0], "train_sequences": ["a"],
          "generate": {"sequences": 4}}
CALIBRATION = CameraCalibration.aideck().to_dict()
CALIBRATION_K = {"width": 320, "height": 320, "K": [184, 0, 160, 0, 184, 160, 0, 0, 1], "D": [-0.1, 0.02]}


@FUZZ
@given(text=documents(RECIPE, yaml_dump))
@deep(DEEP_YAML, "text")
@example(text=b"labeled: " + b"9" * 5000)  # past Python's integer-string limit: PyYAML's int() raises ValueError
def test_a_recipe_is_loaded_or_refused_in_one_line(tmp_path, text):
    path = tmp_path / "recipe.yaml"
    path.write_bytes(text)
    if accepted_or_one_line(lambda: load_recipe(path)):
        config = load_recipe(path)  # what it accepted is usable: the types the partition and labelling use
        assert isinstance(config.name, str) and isinstance(config.labeled, int) and math.isfinite(config.led_guard_s)
        assert all(math.isfinite(v) for v in config.visible_range_m)


@FUZZ
@given(file=st.one_of(*(st.tuples(st.just(suffix), documents(valid, dump)) for valid in (CALIBRATION, CALIBRATION_K)
                        for suffix, dump in ((".yaml", yaml_dump), (".json", json_dump)))))
@deep([(".yaml", text) for text in DEEP_YAML] + [(".json", text) for text in DEEP_JSON], "file")
def test_a_calibration_file_is_loaded_or_refused_in_one_line(tmp_path, file):
    suffix, text = file
    path = tmp_path / f"camera{suffix}"
    path.write_bytes(text)
    if accepted_or_one_line(lambda: CameraCalibration.load(path)):
        calibration = CameraCalibration.load(path)
        assert np.isfinite(calibration.project(np.array([[0.0, 0.0, 1.0]]))).all()  # usable, not only parsed


def _manifest() -> dict:
    counts = {"frames": 2, "visible": 2, "led_on": 1, "led_off": 1, "led_unknown": 0, "by_exposure": {"normal": 2},
              "sequences": [0]}
    return {"format_version": 1, "name": "lab", "description": "", "seed": 0, "image_size": [SIZE, SIZE],
            "calibration": CameraCalibration.aideck(SIZE).to_dict(), "exposures": ["normal"],
            "sources": [{"path": "a.mcap"}], "counts": {"T_l": counts, "T_u": dict(counts), "Q": dict(counts)},
            "frames": 6, "excluded": {"a.mcap": {"no pose": 1}},
            "ground_truth_check": {"median_error_px": 0.1, "worst_p99_error_px": 0.5, "min_led_agreement": 1.0}}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A 6-frame dataset directory of `SIZE` px frames and its valid manifest."""
    path = tmp_path_factory.mktemp("fuzz") / "data"
    path.mkdir()
    n = 6
    np.save(path / "images.npy", np.zeros((n, SIZE, SIZE), np.uint8))
    np.savez(path / "labels.npz", u=np.full(n, 8.0, np.float32), v=np.full(n, 8.0, np.float32),
             visible=np.ones(n, bool), led=np.ones(n, np.int8), split=np.repeat(np.arange(3, dtype=np.uint8), 2),
             sequence=np.zeros(n, np.int32), exposure=np.zeros(n, np.int8), distance=np.ones(n, np.float32),
             pose=np.zeros((n, 7), np.float32), timestamp=np.arange(n, dtype=np.int64),
             frame_id=np.arange(n, dtype=np.int64))
    (path / "manifest.json").write_text(json.dumps(_manifest()))
    return path


@FUZZ
@given(text=documents(_manifest(), json_dump))
@deep(DEEP_JSON, "text")
def test_a_manifest_is_read_or_refused_in_one_line(dataset, text):
    (dataset / "manifest.json").write_bytes(text)
    try:
        data = open_dataset(dataset)
        summary_lines(data)  # what `cfkit info DIR` and `cfkit split --summary` print
        data.calibration  # noqa: B018 - what `viz` and `deploy` read
    except CfkitError as exc:
        assert "\n" not in str(exc), repr(exc)


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory) -> tuple[Path, dict]:
    """A run directory over `dataset` (weights of the reference network, no checkpoint) and its config."""
    path = tmp_path_factory.mktemp("fuzz") / "run"
    path.mkdir()
    (dataset / "manifest.json").write_text(json.dumps(_manifest()))
    config = TrainConfig(dataset=str(dataset), out=str(path), epochs=2)
    valid = make_run_config(config, open_dataset(dataset), torch.device("cpu"), "fp32")
    save_weights(path, LedPretextFCN("reference").state_dict())
    return path, valid


@settings(FUZZ, max_examples=60)  # each example loads the network: half as many
@given(data=st.data())
def test_a_run_config_is_read_or_refused_in_one_line(dataset, run, data):
    path, valid = run
    (dataset / "manifest.json").write_text(json.dumps(_manifest()))
    (path / "config.json").write_bytes(data.draw(documents(valid, json_dump)))
    accepted_or_one_line(lambda: read_config(path, require=("image_size", "strategy")))  # eval's reading
    accepted_or_one_line(lambda: load_trained(path))  # eval, export, replay, fly-track
    accepted_or_one_line(lambda: check_architecture(path))  # export
    config = TrainConfig(dataset=str(dataset), out=str(path), epochs=2)
    accepted_or_one_line(lambda: begin_run(config, resume=True))  # train --resume, up to the checkpoint


LINE = encode_frame(17, 1_712_345_678_901_234_567, {"target": [1, 2, 0.5, 0, 0, 0, 1]}).rstrip(b"\n")
HELLO = encode_hello(100.0, {"environment": "mocap-lab"}).rstrip(b"\n")


@FUZZ
@given(line=documents(json.loads(LINE), json_dump) | documents(json.loads(HELLO), json_dump))
@deep(DEEP_JSON, "line")
@example(line=b'{"seq": 1e999, "time_ns": 1, "bodies": {}}')
@example(line=b'{"seq": 1, "time_ns": 1, "bodies": {"t": [' + b"9" * 400 + b", 0, 0, 0, 0, 0, 1]}}")
@example(line=b'{"seq": ' + b"9" * 400 + b', "time_ns": 1, "bodies": {}}')
@example(line=b'{"cfkit_mocap": 1, "rate_hz": ' + b"9" * 400 + b"}")
def test_a_mocap_line_is_decoded_or_refused(line):
    # Before: OverflowError on 1e999 or a 400-digit number, RecursionError on 60,000 brackets, out of the
    # client's read thread (`cfkit record` landed, then reported a bug).
    try:
        seq, frame = decode_frame(line, 0)
        assert -(1 << 63) <= seq < 1 << 63 and -(1 << 63) <= frame.capture_time_ns < 1 << 63  # recordable as int64
    except MocapStreamError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 300
    try:
        rate_hz, info = decode_hello(line)
        assert isinstance(rate_hz, float) and isinstance(info, dict)
    except MocapStreamError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 300


@pytest.mark.parametrize(("name", "text", "message"), [
    ("eval.json", "[]", "corrupt eval figures (not a JSON object)"),
    ("eval.json", "\xff", "not UTF-8"),
    ("dummy.json", '{"u": 1' + "0" * 400 + ', "v": 0}', "corrupt DUMMY guess"),  # OverflowError before
    ("dummy.json", '{"u": 1}', "corrupt DUMMY guess"),  # KeyError before
])
def test_a_run_file_of_another_shape_is_one_line(tmp_path, name, text, message):
    from cfkit.learn.run import read_dummy, read_eval

    (tmp_path / name).write_bytes(text.encode("latin-1"))
    with pytest.raises(CfkitError, match=re.escape(message)) as caught:
        (read_eval if name == "eval.json" else read_dummy)(tmp_path)
    assert "\n" not in str(caught.value)
