"""`cfkit sim generate`: simulated sequences in virtual time, through the same plan, LED schedule and
recorder as `cfkit record`.

Sequence `i` of a run with seed `K` uses room `environments[i % n]` and exposure `(i // n) % 3`, so all
room/exposure pairs appear; its plan, LED schedule, drone wobble and camera noise all derive from
`(K, i)`. Virtual time starts at a fixed epoch, so the same seed gives the same files byte for byte apart
from the `created_utc` metadata value.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from cfkit.errors import ConfigError
from cfkit.flight.coverage import Coverage
from cfkit.flight.led_schedule import LED_MODES
from cfkit.flight.session import SequenceRecorder
from cfkit.io.recording import TOPIC_GROUND_TRUTH, RecordingWriter, SequenceMetadata, ground_truth_message
from cfkit.leds import shared_state
from cfkit.record.plan import FlightPlan
from cfkit.record.script import sequence_script, sequence_seeds

log = logging.getLogger(__name__)

PHYSICS_HZ = 200.0
VIRTUAL_EPOCH_NS = 1_704_067_200 * 10**9  # 2024-01-01T00:00:00Z; sequence i starts i hours later
SEQUENCE_SPACING_NS = 3600 * 10**9
CAMERA_LATENCY_NS = 25_000_000  # AI-deck capture to host (SPI + WiFi), as typical for the stock streamer
MOCAP_LATENCY_NS = 2_000_000
LED_DELAY_S = 0.03  # command sent to the LEDs actually changing (radio + param handling)


@dataclass(frozen=True)
class GenerateConfig:
    """Options of `cfkit sim generate`.

    Attributes:
        out: output directory (one `seq-NNNN.mcap` per sequence).
        sequences: number of sequences.
        duration_s: length of each, s.
        fps: camera frame rate, Hz.
        mocap_hz: motion-capture rate, Hz.
        setpoint_hz: rate at which both drones get setpoints, Hz.
        seed: seed of the whole run.
        environments: rooms to rotate over.
        led_mode: LED schedule mode.
        led_interval_s: range of the random intervals between LED switches, s.
        distance_range_m: camera-to-target distances the flights cover, m.
        workers: parallel processes.
        first_index: index of the first sequence (to extend a data set).
    """

    out: Path
    sequences: int = 4
    duration_s: float = 30.0
    fps: float = 10.0
    mocap_hz: float = 100.0
    setpoint_hz: float = 20.0
    seed: int = 0
    environments: tuple[str, ...] = ("mocap-lab", "office", "warehouse")
    led_mode: str = "toggle"
    led_interval_s: tuple[float, float] = (1.0, 4.0)
    distance_range_m: tuple[float, float] = (0.2, 2.0)
    workers: int = 1
    first_index: int = 0

    def __post_init__(self) -> None:
        from cfkit.sim.environments import environment_names

        if self.sequences < 1:
            raise ConfigError(f"--sequences must be at least 1, got {self.sequences}")
        if self.duration_s <= 0 or self.fps <= 0 or self.mocap_hz <= 0:
            raise ConfigError("--duration and --fps must be positive")
        if self.fps > 100:
            raise ConfigError(f"--fps {self.fps} is above what the simulated camera delivers (100)")
        if self.mocap_hz > PHYSICS_HZ or self.setpoint_hz > PHYSICS_HZ:
            raise ConfigError(f"motion capture and setpoint rates must not exceed the {PHYSICS_HZ:g} Hz physics rate")
        unknown = [e for e in self.environments if e not in environment_names()]
        if unknown or not self.environments:
            raise ConfigError(f"unknown environment {unknown[0] if unknown else '(none)'!r}; choose from "
                              f"{', '.join(environment_names())}")
        if not 0 < self.led_interval_s[0] <= self.led_interval_s[1]:
            raise ConfigError(f"bad LED switch interval {self.led_interval_s}: MIN,MAX with 0 < MIN <= MAX, s")
        if not 0.1 <= self.distance_range_m[0] < self.distance_range_m[1] <= 4.0:
            raise ConfigError(f"bad distance range {self.distance_range_m}: MIN,MAX within 0.1-4 m, MIN < MAX")
        if self.led_mode not in LED_MODES:
            raise ConfigError(f"unknown LED mode {self.led_mode!r}; choose from {', '.join(LED_MODES)}")
        if self.workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {self.workers}")


@dataclass
class SequenceReport:
    """What one generated sequence holds."""

    index: int
    path: Path
    environment: str
    exposure: str
    frames: int
    coverage: dict
    coverage_png: Path | None = None
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def sequence_path(out: Path, index: int) -> Path:
    return Path(out) / f"seq-{index:04d}.mcap"


def generate_sequence(config: GenerateConfig, index: int, on_frame: Callable[[], None] | None = None) -> SequenceReport:
    """Simulate and record sequence `index` of a run."""
    from cfkit.exposure import EXPOSURES
    from cfkit.sim.world import SimWorld

    started = time.perf_counter()
    environment = config.environments[index % len(config.environments)]
    exposure = (index // len(config.environments)) % len(EXPOSURES)
    seeds = sequence_seeds(config.seed, index)
    world = SimWorld(environment, seed=int(seeds[0].generate_state(1)[0]), exposure=exposure)
    env = world.scene_renderer.environment
    # The same plan and LED schedule as `cfkit record --seed K` flies (sequence index 0 there).
    script = sequence_script(config.seed, index, config.duration_s, tuple(env.flight_min), tuple(env.flight_max),
                             world.calibration, world.T_body_camera, config.led_mode, config.led_interval_s,
                             config.distance_range_m)
    plan, schedule = script.plan, script.schedule
    _place(world, plan)

    path = sequence_path(config.out, index)
    metadata = SequenceMetadata(
        sequence_id=path.stem, exposure=EXPOSURES[exposure].name, led_mode=config.led_mode, seed=config.seed,
        simulated=True, calibration=world.calibration, T_body_camera=world.T_body_camera, environment=environment,
        created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        extra={"sequence_index": str(index), "fps": f"{config.fps:g}", "mocap_hz": f"{config.mocap_hz:g}"},
    )
    coverage = Coverage(world.calibration.width, world.calibration.height)
    t0_ns = VIRTUAL_EPOCH_NS + index * SEQUENCE_SPACING_NS
    # Physics at a fixed 200 Hz; motion capture, setpoints and frames each on their own clock, so frames fall
    # between motion-capture samples as they do in the lab.
    dt = 1.0 / PHYSICS_HZ
    steps = round(config.duration_s * PHYSICS_HZ)
    frame_every = PHYSICS_HZ / config.fps
    mocap_every = PHYSICS_HZ / config.mocap_hz
    setpoint_every = PHYSICS_HZ / config.setpoint_hz
    next_mocap = next_setpoint = 0.0
    latency_rng = np.random.default_rng(seeds[2].spawn(1)[0])
    pending_leds: list[tuple[float, int]] = []
    next_frame, frame_id = 0.0, 0
    with RecordingWriter(path, metadata, fsync=False) as writer:
        recorder = SequenceRecorder(writer)
        recorder.camera_setup(world.calibration, world.T_body_camera, t0_ns)
        for step in range(steps + 1):
            t = step * dt
            now_ns = t0_ns + round(t * 1e9)
            switches = [schedule.events[0]] if step == 0 else schedule.switches_between(t - dt, t)
            for switch_t, bitmask in switches:
                recorder.led(bitmask, t0_ns + round(switch_t * 1e9))
                pending_leds.append((switch_t + LED_DELAY_S, bitmask))
            while pending_leds and pending_leds[0][0] <= t:
                world.led_bitmask = pending_leds.pop(0)[1]
            if step >= next_setpoint - 1e-9:
                next_setpoint += setpoint_every
                for name, drone, setpoint in (("target", world.target, plan.target_setpoint(t)),
                                              ("observer", world.observer, plan.observer_setpoint(t))):
                    drone.set_position_setpoint(setpoint.position, setpoint.yaw, setpoint.velocity)
                    recorder.setpoint(name, setpoint, now_ns)
            if step:
                world.step(dt)
            if step >= next_mocap - 1e-9:
                next_mocap += mocap_every
                for name, drone in (("target", world.target), ("observer", world.observer)):
                    recorder.pose(name, drone.position, drone.quaternion, now_ns, now_ns + MOCAP_LATENCY_NS)
            if step >= next_frame - 1e-9:
                next_frame += frame_every
                scene = world.scene()
                image = world.render(scene)
                truth = world.ground_truth(scene)
                receive_ns = now_ns + CAMERA_LATENCY_NS + int(latency_rng.integers(0, 5_000_000))
                recorder.frame(image, frame_id, now_ns, receive_ns, (truth.u, truth.v) if truth.visible else None)
                led = shared_state(world.led_bitmask)
                writer.write(TOPIC_GROUND_TRUTH,
                             ground_truth_message(frame_id, truth.u, truth.v, truth.visible, truth.distance_m,
                                                  truth.T_camera_target, led, exposure, now_ns),
                             receive_ns, now_ns)
                coverage.add(truth.u, truth.v, truth.visible, truth.distance_m, led)
                frame_id += 1
                if on_frame is not None:
                    on_frame()
    png = path.with_suffix(".coverage.png")
    coverage.save_png(png, f"{path.stem}: {environment}, exposure {EXPOSURES[exposure].name}, LEDs {config.led_mode}")
    return SequenceReport(index, path, environment, EXPOSURES[exposure].name, frame_id, coverage.summary(), png,
                          time.perf_counter() - started)


def _place(world, plan: FlightPlan) -> None:
    """Start both drones hovering exactly where the plan begins."""
    for drone, setpoint in ((world.target, plan.target_setpoint(0.0)), (world.observer, plan.observer_setpoint(0.0))):
        drone.state.position[:] = setpoint.position
        drone.state.yaw = setpoint.yaw
        drone.set_position_setpoint(setpoint.position, setpoint.yaw)


def _generate_one(config: GenerateConfig, index: int) -> SequenceReport:
    return generate_sequence(config, index)


def generate(config: GenerateConfig, on_progress: Callable[[int, int], None] | None = None) -> list[SequenceReport]:
    """Generate all sequences of a run (in parallel with `workers > 1`).

    Args:
        config: the run.
        on_progress: called as `(frames done, frames total)` while it works.

    Returns:
        One report per sequence, in index order.
    """
    config.out.mkdir(parents=True, exist_ok=True)
    indices = range(config.first_index, config.first_index + config.sequences)
    frames_per_sequence = int(np.floor(config.duration_s * config.fps)) + 1
    total = frames_per_sequence * config.sequences
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if on_progress is not None:
            on_progress(done, total)

    reports = []
    if config.workers == 1:
        for index in indices:
            reports.append(generate_sequence(config, index, tick))
    else:
        with ProcessPoolExecutor(max_workers=config.workers) as pool:
            futures = {pool.submit(_generate_one, config, index): index for index in indices}
            for future in as_completed(futures):
                report = future.result()
                reports.append(report)
                done += report.frames
                if on_progress is not None:
                    on_progress(done, total)
    return sorted(reports, key=lambda r: r.index)
