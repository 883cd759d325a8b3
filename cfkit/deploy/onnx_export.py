"""ONNX of the float model, checked against PyTorch with onnxruntime.

The graph takes `image` `[B, 1, H, W]` float in [0, 1] (batch dynamic, size fixed to the run's) and returns
`logits` `[B, 2, H/8, W/8]`, the same tensors as `LedPretextFCN.forward`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from cfkit.deploy.quantize import images_to_tensor
from cfkit.errors import CfkitError
from cfkit.learn.model import LedPretextFCN

OPSET = 17
TOLERANCE = 1e-4  # float32 graphs from two runtimes: differences are rounding, far below this


class OnnxMismatch(CfkitError):
    """onnxruntime and PyTorch disagree on the exported graph (the export failed: exit code 1)."""

    exit_code = 1

    def __init__(self, path: Path, max_abs_diff: float):
        self.path = path
        self.max_abs_diff = max_abs_diff
        super().__init__(f"{path}: onnxruntime and PyTorch differ by {max_abs_diff:.3g} (tolerance {TOLERANCE:g})")


def export_onnx(model: LedPretextFCN, image_size: tuple[int, int], path: Path) -> Path:
    """Write the float model as ONNX.

    Args:
        model: the float model (eval mode).
        image_size: `(height, width)` the graph takes.
        path: the `.onnx` file to write.
    """
    example = torch.zeros(1, 1, *image_size)
    with warnings.catch_warnings():
        # torch 2.13's default exporter needs onnxscript; the TorchScript one (deprecated, still shipped)
        # covers this plain conv net and needs nothing more.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(model.eval(), (example,), str(path), dynamo=False, opset_version=OPSET,
                          input_names=["image"], output_names=["logits"],
                          dynamic_axes={"image": {0: "batch"}, "logits": {0: "batch"}})
    return path


def check_onnx(path: Path, model: LedPretextFCN, images: np.ndarray) -> float:
    """Run the ONNX file with onnxruntime and PyTorch on uint8 frames `(B, H, W)`.

    Returns:
        The largest absolute logit difference.

    Raises:
        OnnxMismatch: above `TOLERANCE`.
    """
    import onnx
    import onnxruntime

    onnx.checker.check_model(onnx.load(str(path)))
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = images_to_tensor(images)
    with torch.no_grad():
        expected = model.eval()(x).numpy()
    got = session.run(["logits"], {"image": x.numpy()})[0]
    diff = float(np.max(np.abs(got - expected))) if got.shape == expected.shape else float("inf")
    if not diff <= TOLERANCE:
        raise OnnxMismatch(path, diff)
    return diff
