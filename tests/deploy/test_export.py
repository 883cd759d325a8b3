import json

import numpy as np
import pytest
import torch
from torch import nn

from cfkit.deploy.blob import load_blob
from cfkit.deploy.export import ExportConfig, export_run
from cfkit.deploy.intmodel import run_integer
from cfkit.deploy.onnx_export import OnnxMismatch, check_onnx, export_onnx
from cfkit.errors import ConfigError, InputError
from cfkit.learn.model import LedPretextFCN
from tests.deploy.synthetic import write_dataset, write_run


@pytest.fixture(scope="module")
def exported(tmp_path_factory, trained_run, synthetic_dataset):
    out = tmp_path_factory.mktemp("export")
    return export_run(ExportConfig(run_dir=trained_run, out_dir=out, calib=synthetic_dataset, qat_epochs=1))


def test_export_writes_blob_header_onnx_and_report(exported, synthetic_dataset):
    files = exported.files
    assert all(path.is_file() for path in files.values())
    report = json.loads(files["report"].read_text())
    assert report == exported.report
    assert report["variant"] == "reference" and report["image_size"] == [64, 64]
    assert report["macs_per_frame"] == 4_198_400
    acc = report["accuracy"]
    visible_q = np.load(synthetic_dataset / "labels.npz")["visible"][-64:]  # Q is the last 64 frames
    assert acc["frames"] == 64 and acc["visible"] == int(visible_q.sum())
    assert acc["float"]["p30"] >= 0.85  # the tiny model learned the synthetic task (0.898-1.0 on the CPUs tried)
    assert acc["p30_drop_points"] <= 1.0 and acc["meets_target"] is True
    assert report["calibration"]["qat_epochs"] == 1 and len(report["calibration"]["qat_losses"]) == 1
    assert report["onnx"]["max_abs_diff_vs_torch"] < 1e-4
    plan = report["memory_plan"]
    assert plan["blob_bytes"] == files["blob"].stat().st_size and plan["fits_l2"]
    assert report["gap8_estimate"]["paper_measured_fps"] == 21.0
    header = files["header"].read_text()
    assert f"#define CFK_MODEL_ARENA_BYTES {plan['arena_bytes']}u" in header
    assert report["blob"]["crc32"] in header


def test_exported_blob_is_the_integer_model_of_the_report(exported, synthetic_dataset):
    model = load_blob(exported.files["blob"])
    frames = np.load(synthetic_dataset / "images.npy")[:5]
    assert np.array_equal(run_integer(model, frames), run_integer(exported.integer_model, frames))


def test_onnx_check_catches_a_graph_of_another_model(tmp_path):
    torch.manual_seed(0)
    model = LedPretextFCN().eval()
    path = export_onnx(model, (32, 32), tmp_path / "m.onnx")
    frames = np.random.default_rng(0).integers(0, 256, (2, 32, 32), dtype=np.uint8)
    assert check_onnx(path, model, frames) < 1e-4
    other = LedPretextFCN().eval()
    with pytest.raises(OnnxMismatch, match="onnxruntime and PyTorch differ"):
        check_onnx(path, other, frames)


def test_a_run_of_another_architecture_is_refused(tmp_path, synthetic_dataset):
    paper_weights = write_run(tmp_path / "paper-as-reference", LedPretextFCN("paper"), "reference", 64)
    with pytest.raises(InputError, match="not the 'reference' FCN of the config, another architecture"):
        export_run(ExportConfig(run_dir=paper_weights, out_dir=tmp_path, calib=synthetic_dataset))
    autoencoder = nn.Sequential(nn.Conv2d(1, 4, 3), nn.ReLU(), nn.ConvTranspose2d(4, 1, 3))
    foreign = write_run(tmp_path / "ae", autoencoder, "reference", 64)
    with pytest.raises(InputError, match=r"model\.pt: weights are not the 'reference' FCN.*missing: layers"):
        export_run(ExportConfig(run_dir=foreign, out_dir=tmp_path, calib=synthetic_dataset))
    frontnet = write_run(tmp_path / "frontnet", autoencoder, "frontnet", 64)
    with pytest.raises(InputError, match="'frontnet' is not an LED-pretext FCN variant"):
        export_run(ExportConfig(run_dir=frontnet, out_dir=tmp_path, calib=synthetic_dataset))


def test_a_calibration_set_of_the_wrong_size_is_refused(tmp_path, trained_run):
    other = write_dataset(tmp_path / "data-96", 96, counts=(4, 4, 4))
    with pytest.raises(InputError, match="images are 96x96 px, the run was trained on 64x64"):
        export_run(ExportConfig(run_dir=trained_run, out_dir=tmp_path, calib=other))


def test_missing_or_broken_inputs_are_named(tmp_path, trained_run):
    with pytest.raises(ConfigError, match="no calibration set: pass --calib"):
        export_run(ExportConfig(run_dir=trained_run, out_dir=tmp_path))
    with pytest.raises(InputError, match="not a dataset directory"):
        export_run(ExportConfig(run_dir=trained_run, out_dir=tmp_path, calib=tmp_path))
    with pytest.raises(InputError, match="not a run directory"):
        export_run(ExportConfig(run_dir=tmp_path / "nothing", out_dir=tmp_path, calib=tmp_path))
    with pytest.raises(ConfigError, match="--qat-epochs"):
        ExportConfig(run_dir=trained_run, out_dir=tmp_path, qat_epochs=-1)
