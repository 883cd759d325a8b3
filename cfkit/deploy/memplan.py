"""The row-band schedule of the C core and the GAP8 L2 memory plan.

The first layer's full output (8 x 320 x 320 bytes) alone exceeds the GAP8's 512 KB L2, so the core never
holds a whole intermediate map. It streams the frame through the network in row bands: a step computes a
band of up to `band_rows` consecutive rows of one layer, and the next step is found by pulling from the
output: starting at the output layer, take the layer's next band; if the rows of the layer below that it
reads (`s * last - p + k - 1`) are not all computed yet, go down one layer and repeat; else compute it.

    next step: l = last
               loop: first = done[l] + 1; last = min(first + band_rows, H_l) - 1
                     if l == 0 or done[l-1] >= min(H_{l-1} - 1, s_l * last - p_l + k_l - 1): return (l, first, last)
                     l = l - 1

Every row is computed once, as late as possible, so each intermediate layer's output lives in a ring of a few
rows (row `r` in slot `r mod ring_rows[l]`): about the next layer's kernel height for one-row bands. The
ring sizes are found by running the schedule once and taking, at every write, the span from the first row
the next layer still reads to the last row written. The image is read in place and the output layer writes
straight into the output maps. The C core (`cfk_session_init`) runs the same schedule and must find the same
numbers; the tests compare them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from cfkit.deploy.intmodel import IntegerModel

L2_BYTES = 512 * 1024

# sizeof(cfk_model_t) + sizeof(cfk_session_t) on a 32-bit target (RV32, ilp32), as the cross-compiled
# core reports it; the cross-compilation test checks this number.
CORE_STATE_BYTES_ILP32 = 4360

# What the GAP8 app keeps in L2 besides the core's buffers. Estimates, not measurements (see docs/deploy.md).
CAMERA_CAPTURE_BYTES = 324 * 324  # one HM01B0 full-frame capture; the app crops it to 320x320 in place
CAMERA_BUFFERS = 2  # capture the next frame while the cluster runs on this one
APP_CODE_AND_DATA_BYTES = 96 * 1024  # FreeRTOS + PMSIS drivers + app + core code and static data
FC_STACKS_AND_CPX_BYTES = 12 * 1024  # fabric-controller task stacks, CPX/UART buffers


@dataclass(frozen=True)
class Step:
    """One step of the schedule: rows `first .. first + count - 1` of layer `layer`'s output."""

    layer: int
    first: int
    count: int


def check_band_rows(model: IntegerModel, band_rows: int) -> None:
    """Raises ValueError unless `1 <= band_rows <= the first layer's output height`."""
    tallest = max(layer.out_size[0] for layer in model.layers)
    if not 1 <= band_rows <= tallest:
        raise ValueError(f"band height must be 1 to {tallest} rows, got {band_rows}")


def schedule(model: IntegerModel, band_rows: int) -> Iterator[Step]:
    """The steps of one frame, in order (see the module docstring)."""
    check_band_rows(model, band_rows)
    layers = model.layers
    done = [-1] * len(layers)
    last_layer = len(layers) - 1
    while done[last_layer] < layers[last_layer].out_size[0] - 1:
        i = last_layer
        while True:
            first = done[i] + 1
            last = min(first + band_rows, layers[i].out_size[0]) - 1
            if i == 0:
                break
            layer = layers[i]
            need = min(layers[i - 1].out_size[0] - 1, layer.stride * last - layer.pad + layer.kernel - 1)
            if done[i - 1] >= need:
                break
            i -= 1
        yield Step(i, first, last - first + 1)
        done[i] = last


def ring_rows(model: IntegerModel, band_rows: int) -> list[int]:
    """Capacity in rows of the output ring of every layer but the last."""
    layers = model.layers
    rows = [0] * (len(layers) - 1)
    done = [-1] * len(layers)
    for step in schedule(model, band_rows):
        if step.layer < len(layers) - 1:
            nxt = layers[step.layer + 1]
            oldest_needed = min(step.first, max(0, nxt.stride * (done[step.layer + 1] + 1) - nxt.pad))
            rows[step.layer] = max(rows[step.layer], step.first + step.count - oldest_needed)
        done[step.layer] = step.first + step.count - 1
    return rows


def step_count(model: IntegerModel, band_rows: int) -> int:
    """Steps per frame (each ends with a barrier of the cluster cores on the GAP8)."""
    return sum(1 for _ in schedule(model, band_rows))


@dataclass(frozen=True)
class MemoryPlan:
    """Bytes the network needs at run time.

    Attributes:
        band_rows: rows per band (step).
        steps: schedule steps per frame.
        ring_rows: ring capacity (rows) of each intermediate layer.
        ring_bytes: bytes of each ring.
        blob_bytes: the weight blob (int8 weights, int32 k, int64 lambda, layer table, header).
        input_bytes: the uint8 input frame.
        output_bytes: both int32 output maps.
        arena_bytes: the work arena the C core carves the rings from (each ring 8-byte aligned).
        core_state_bytes: the core's model and session structs on a 32-bit target.
        core_total_bytes: everything the core touches during a frame (the core's reported peak on GAP8).
        platform: the GAP8 app's other L2 contents (estimates).
        l2_total_bytes: core plus platform, with the camera buffers in place of the input frame.
        l2_bytes: the GAP8's L2 size.
    """

    band_rows: int
    steps: int
    ring_rows: tuple[int, ...]
    ring_bytes: tuple[int, ...]
    blob_bytes: int
    input_bytes: int
    output_bytes: int
    arena_bytes: int
    core_state_bytes: int
    core_total_bytes: int
    platform: dict[str, int] = field(default_factory=dict)
    l2_total_bytes: int = 0
    l2_bytes: int = L2_BYTES

    @property
    def fits_l2(self) -> bool:
        return self.l2_total_bytes <= self.l2_bytes

    def to_dict(self) -> dict:
        return {
            "band_rows": self.band_rows, "steps": self.steps,
            "ring_rows": list(self.ring_rows), "ring_bytes": list(self.ring_bytes),
            "activation_bytes": sum(self.ring_bytes),
            "blob_bytes": self.blob_bytes, "input_bytes": self.input_bytes, "output_bytes": self.output_bytes,
            "arena_bytes": self.arena_bytes,
            "core_state_bytes": self.core_state_bytes, "core_total_bytes": self.core_total_bytes,
            "platform_estimates": dict(self.platform), "l2_total_bytes": self.l2_total_bytes,
            "l2_bytes": self.l2_bytes, "fits_l2": self.fits_l2,
        }


def memory_plan(model: IntegerModel, band_rows: int, blob_bytes: int) -> MemoryPlan:
    """The memory plan of `model` run in bands of `band_rows` output rows, with a blob of `blob_bytes`."""
    rows = ring_rows(model, band_rows)
    ring_bytes = [r * layer.out_size[1] * layer.out_channels for r, layer in zip(rows, model.layers[:-1], strict=True)]
    input_bytes = model.in_size[0] * model.in_size[1]
    output_bytes = 4 * model.out_channels * model.out_size[0] * model.out_size[1]
    arena = sum((b + 7) & ~7 for b in ring_bytes)
    core_total = blob_bytes + input_bytes + arena + output_bytes + CORE_STATE_BYTES_ILP32
    platform = {
        "camera_buffers": CAMERA_BUFFERS * max(CAMERA_CAPTURE_BYTES, input_bytes),
        "app_code_and_data": APP_CODE_AND_DATA_BYTES,
        "fc_stacks_and_cpx": FC_STACKS_AND_CPX_BYTES,
    }
    # The frame the core reads is one of the camera buffers (cropped in place), so it is not counted twice.
    l2_total = core_total - input_bytes + sum(platform.values())
    return MemoryPlan(band_rows, step_count(model, band_rows), tuple(rows), tuple(ring_bytes), blob_bytes,
                      input_bytes, output_bytes, arena, CORE_STATE_BYTES_ILP32, core_total, platform, l2_total)
