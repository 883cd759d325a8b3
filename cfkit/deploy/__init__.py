"""Deployment: the trained FCN as an integer network for the AI-deck's GAP8, and the files `firmware_app/` runs.

- `intmodel`: the integer network (int8 weights, uint8 activations, int32 accumulators, requantization
  `y = clip((k * acc + lambda) >> d)` with 64-bit intermediates) and its numpy reference implementation, the
  specification the C core in `firmware_app/gap8/core` matches bit for bit.
- `quantize`: calibration of activation ranges, float -> integer conversion, quantization-aware fine-tuning.
- `blob`: the binary weight blob and C header (format version, CRC-32), and its reader.
- `memplan`: the row-band schedule and the GAP8 L2 memory plan. `cycles`: the GAP8 cycle model.
- `onnx_export`: ONNX of the float model, checked with onnxruntime. `export`: `cfkit export`.
- `ccore`: builds the C core with the system compiler and calls it through ctypes (tests, benchmarks).
- `message`: the per-frame result the GAP8 sends to the STM32.
"""
