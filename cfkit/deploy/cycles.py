"""A MAC/cycle model of the GAP8 cluster running the integer network, and the frame rate it implies.

Per convolution layer, cycles = MACs / (peak MAC/cycle x SIMD lane use x output-channel use):
- peak: what the best published int8 kernels sustain on the 8-core cluster at their best layer shapes
  (PULP-NN: up to 15.5 MAC/cycle, requantization included; DORY's GAP8 target quotes a 32 MAC/cycle
  hardware peak, 8 cores x 4-way SIMD dot product);
- SIMD lane use: the reduction (kernel x kernel x input channels) runs in 4-way dot products, so a
  reduction of 9 (the first layer, one input channel) fills 9 of 12 lanes;
- output-channel use: those kernels compute 4 output channels per inner loop; 2 channels (the output
  layer) leave half of it idle.
Pooling costs one 4-way SIMD max per 4 values; every schedule step ends with a cluster barrier; decoding
(argmax, 1,600 table sigmoids) runs on one core. Camera capture and the crop run on the fabric controller
in parallel with the cluster and are not counted; data movement L2 <-> L1 is assumed hidden behind compute
(DORY double-buffers it), which is the optimistic part of the model.

Scenario `portable` is this repository's plain C core without Xpulp builtins: the PULP-NN paper measures
its kernels at 63x one plain RV32IMC core, i.e. a plain core at 15.5 / 63 MAC/cycle, times 8 cores.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from cfkit.deploy.intmodel import IntegerModel
from cfkit.deploy.memplan import step_count

PAPER_FPS = 21.0  # measured aboard by the paper (section V-E), NEMO/DORY deployment


@dataclass(frozen=True, kw_only=True)
class CycleModel:
    """Assumptions of the cycle model (see the module docstring for their sources).

    Attributes:
        name: scenario name.
        clock_hz: cluster clock (NanoCockpit and GreenWaves' benchmarks run it at 175 MHz).
        cores: cluster cores.
        peak_macs_per_cycle: sustained MAC/cycle of the whole cluster on a well-shaped layer.
        simd_lanes: MACs per dot-product instruction.
        channel_block: output channels per kernel inner loop.
        barrier_cycles: one cluster barrier (estimate).
        decode_cycles_per_cell: argmax + table sigmoid per output cell, one core (estimate).
    """

    name: str = "pulp-nn"
    clock_hz: float = 175e6
    cores: int = 8
    peak_macs_per_cycle: float = 15.5
    simd_lanes: int = 4
    channel_block: int = 4
    barrier_cycles: float = 50.0
    decode_cycles_per_cell: float = 30.0


PULP_NN = CycleModel()
PORTABLE = CycleModel(name="portable", peak_macs_per_cycle=8 * 15.5 / 63, simd_lanes=1, channel_block=1)


def _use(count: int, block: int) -> float:
    return count / (math.ceil(count / block) * block)


def estimate(model: IntegerModel, band_rows: int, cycle_model: CycleModel = PULP_NN) -> dict:
    """Cycles and frames/s of one frame.

    Returns:
        `layers` (per layer: kind, MACs, MAC/cycle, cycles), `macs`, `cycles`, `fps`, `macs_per_cycle`
        (whole frame), `ms_per_frame` and the model's assumptions.
    """
    m = cycle_model
    layers, total_cycles, total_macs = [], 0.0, 0
    for layer in model.layers:
        oh, ow = layer.out_size
        if layer.kind == "maxpool":
            values = oh * ow * layer.out_channels * layer.kernel * layer.kernel
            cycles = values / (m.simd_lanes * m.cores)
            layers.append({"kind": "maxpool", "macs": 0, "macs_per_cycle": 0.0, "cycles": cycles})
        else:
            macs = oh * ow * layer.out_channels * layer.in_channels * layer.kernel * layer.kernel
            rate = (m.peak_macs_per_cycle * _use(layer.kernel * layer.kernel * layer.in_channels, m.simd_lanes)
                    * _use(layer.out_channels, m.channel_block))
            cycles = macs / rate
            total_macs += macs
            layers.append({"kind": "conv", "macs": macs, "macs_per_cycle": rate, "cycles": cycles})
        total_cycles += cycles
    total_cycles += step_count(model, band_rows) * m.barrier_cycles
    total_cycles += model.out_size[0] * model.out_size[1] * m.decode_cycles_per_cell
    fps = m.clock_hz / total_cycles
    return {
        "scenario": m.name, "assumptions": asdict(m), "layers": layers, "macs": total_macs,
        "cycles": total_cycles, "macs_per_cycle": total_macs / total_cycles, "fps": fps,
        "ms_per_frame": 1e3 / fps,
    }
