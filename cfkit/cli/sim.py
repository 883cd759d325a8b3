"""`cfkit sim ...`: the simulated world."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cfkit.cli import completion
from cfkit.cli.config import config_option, write_effective_config
from cfkit.cli.defaults import option, pair_text, port_option
from cfkit.errors import ConfigError, OutputError

if TYPE_CHECKING:
    from cfkit.sim.synthetic import GeneratedFrames  # imports numpy and OpenCV: not at CLI start-up

app = typer.Typer(
    help="The simulated world: rooms, drones and the AI-deck camera.",
    epilog="Example: cfkit sim preview --env office --count 16 --out sheet.png --annotate",
    no_args_is_help=True,
    rich_markup_mode="rich",
)

MAX_PREVIEW_FRAMES = 400
GENERATE = "cfkit.record.generate:GenerateConfig"
SYNTHETIC = "cfkit.sim.synthetic:SyntheticConfig"
MULTI = "cfkit.sim.synthetic:MultiConfig"
WRITE_FRAMES = "cfkit.dataset.build:write_frames"
SERVE = "cfkit.sim.serve:ServeConfig"
EFFECTIVE_CONFIG = "config.yaml"  # `cfkit sim generate`'s options, in its --out directory: --config reads it back


@app.command(epilog="Example: cfkit sim envs")
def envs(describe: bool = typer.Option(False, "--describe", help="Add a one-line description of each room.")) -> None:
    """Print the names of the simulated environments, one per line."""
    from cfkit.sim.environments import environment_description, environment_names

    for name in environment_names():
        typer.echo(f"{name}\t{environment_description(name)}" if describe else name)


@app.command(epilog="Example: cfkit sim preview --env mocap-lab --seed 3 --count 16 --out sheet.png --annotate")
def preview(
    env: str = typer.Option("mocap-lab", "--env", autocompletion=completion.environments,
                            help="Environment name (see `cfkit sim envs`)."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed gives the same sheet."),
    count: int = typer.Option(16, "--count", help=f"Number of frames, 1 to {MAX_PREVIEW_FRAMES}."),
    out: Path = typer.Option(..., "--out", help="PNG or JPEG file to write."),
    annotate: bool = typer.Option(False, "--annotate", help="Mark the true target point; print LED state, "
                                  "distance and exposure under each frame."),
) -> None:
    """Write a contact sheet of random simulated camera frames."""
    import cv2

    from cfkit.files import check_output_file
    from cfkit.sim.environments import environment_names
    from cfkit.sim.preview import contact_sheet, render_previews
    from cfkit.text import plural

    if env not in environment_names():
        raise ConfigError(f"unknown environment {env!r}; choose from {', '.join(environment_names())}")
    if not 1 <= count <= MAX_PREVIEW_FRAMES:
        raise ConfigError(f"--count must be between 1 and {MAX_PREVIEW_FRAMES}, got {count}")
    check_output_file(out, (".png", ".jpg", ".jpeg"))
    frames, notes = render_previews(env, seed, count)
    sheet = contact_sheet(frames, notes if annotate else None)
    if not cv2.imwrite(str(out), sheet):
        raise OutputError(out, "OpenCV could not write the image")
    typer.echo(f"wrote {out} ({plural(count, 'frame')} of {env}, seed {seed})")


@app.command(epilog="Example: cfkit sim generate --out recordings/sim-mini --sequences 24 --duration 20 --fps 8 "
                     "--led-interval 0.5,2 --distance-range 0.15,0.6 --workers 2  (datasets/sim-mini.md)")
def generate(
    config_file: Path = config_option(),  # read by its callback, before the other options
    out: Path = typer.Option(..., "--out", help="Output directory: one seq-NNNN.mcap per sequence."),
    sequences: int = option(GENERATE, "sequences", "--sequences", help="Number of sequences."),
    duration: float = option(GENERATE, "duration_s", "--duration", help="Length of each sequence, s."),
    fps: float = option(GENERATE, "fps", "--fps", help="Camera frame rate, Hz."),
    seed: int = option(GENERATE, "seed", "--seed", help="Seed: the same seed gives the same files."),
    env: list[str] = typer.Option(None, "--env", autocompletion=completion.environments,
                                  help="Rooms to rotate over (repeat the option); default: all."),
    led_mode: str = option(GENERATE, "led_mode", "--led-mode", help="LED schedule: toggle, on, off or independent."),
    led_interval: str = option(GENERATE, "led_interval_s", "--led-interval", format=pair_text,
                               help="MIN,MAX seconds between LED switches."),
    distance_range: str = option(GENERATE, "distance_range_m", "--distance-range", format=pair_text,
                                 help="MIN,MAX camera-to-target distance the flights cover, m."),
    workers: int = option(GENERATE, "workers", "--workers", help="Sequences generated in parallel processes."),
    force: bool = typer.Option(False, "--force", help="Replace the contents of an existing --out directory."),
) -> None:
    """Simulate recordings in virtual time, one MCAP file per sequence.

    Simulate recording sequences in virtual time (as fast as it renders) and write them as MCAP, with the
    simulator's ground truth and a coverage report (table and PNG) per sequence."""
    from rich.console import Console

    from cfkit.cli.common import prepare_output_dir, progress
    from cfkit.record.generate import GenerateConfig
    from cfkit.record.generate import generate as run_generate
    from cfkit.sim.environments import environment_names
    from cfkit.text import plural

    config = GenerateConfig(out=out, sequences=sequences, duration_s=duration, fps=fps, seed=seed,
                            environments=tuple(env) if env else tuple(environment_names()), led_mode=led_mode,
                            led_interval_s=_pair(led_interval, "--led-interval"),
                            distance_range_m=_pair(distance_range, "--distance-range"), workers=workers)
    prepare_output_dir(out, force)
    with progress() as bar:
        task = bar.add_task(f"generating {plural(sequences, 'sequence')}", total=None, unit="frames")
        reports = run_generate(config, lambda done, total: bar.update(task, completed=done, total=total))
    Console().print(coverage_table(reports))
    write_effective_config(out / EFFECTIVE_CONFIG)
    typer.echo(f"wrote {plural(len(reports), 'recording')}, coverage PNGs and {EFFECTIVE_CONFIG} to {out}")


@app.command(epilog="Example: cfkit sim synthetic --out data/t-s --count 800 --workers 2  (then: cfkit train "
                     "data/t-s --strategy bas-tl --out runs/t-s)")
def synthetic(
    out: Path = typer.Option(..., "--out", help="Dataset directory to write: every frame in T_l."),
    count: int = option(SYNTHETIC, "count", "--count", help="Frames."),
    size: int = option(SYNTHETIC, "size", "--size", help="Frames of SIZE x SIZE px (a multiple of 8)."),
    seed: int = option(SYNTHETIC, "seed", "--seed", help="Seed: the same seed gives the same frames."),
    distance_range: str = option(SYNTHETIC, "distance_range_m", "--distance-range", format=pair_text,
                                 help="MIN,MAX camera-to-drone distance, m."),
    workers: int = option(SYNTHETIC, "workers", "--workers", help="Parallel processes (the frames are the same)."),
    force: bool = option(WRITE_FRAMES, "force", "--force", help="Replace an existing --out directory."),
) -> None:
    """Render the synthetic set T_s (EDNN's pre-training set) as a dataset directory.

    The target drone in random poses (distance, bearing, yaw, a little roll and pitch, LEDs on or off) over random
    backgrounds that are none of the rooms' scenes (noise, tiles, patches of the rooms' textures, painted clutter,
    point lights) at random brightness and exposure; every frame position-labelled and in T_l, so that cfkit train
    trains on it as on a split dataset."""
    from cfkit.sim.synthetic import SYNTHETIC_DESCRIPTION, SyntheticConfig, render_synthetic

    config = SyntheticConfig(count=count, size=size, seed=seed,
                             distance_range_m=_pair(distance_range, "--distance-range"), workers=workers)
    _write_generated(out, force, "T_l", SYNTHETIC_DESCRIPTION, config.seed,
                     lambda on_progress: render_synthetic(config, on_progress))


@app.command(epilog="Example: cfkit sim multi --out data/multi-2 --count 200 --targets 2  (then: cfkit eval RUN "
                    "data/multi-2 --decode multi)")
def multi(
    out: Path = typer.Option(..., "--out", help="Dataset directory to write: every frame in Q, with targets.npz."),
    count: int = option(MULTI, "count", "--count", help="Frames."),
    targets: int = option(MULTI, "targets", "--targets", help="Drones in view in every frame (2 to 6)."),
    size: int = option(MULTI, "size", "--size", help="Frames of SIZE x SIZE px (a multiple of 8)."),
    seed: int = option(MULTI, "seed", "--seed", help="Seed: the same seed gives the same frames."),
    env: list[str] = typer.Option(None, "--env", "--environment", autocompletion=completion.environments,
                                  help="Rooms to rotate over (repeat the option); default: all."),
    distance_range: str = option(MULTI, "distance_range_m", "--distance-range", format=pair_text,
                                 help="MIN,MAX camera-to-drone distance, m."),
    workers: int = option(MULTI, "workers", "--workers", help="Parallel processes (the frames are the same)."),
    force: bool = option(WRITE_FRAMES, "force", "--force", help="Replace an existing --out directory."),
) -> None:
    """Render a multi-drone test set of the simulated rooms as a dataset directory.

    Frames of the rooms as cfkit sim generate renders them, with several target drones in view at random poses:
    every frame in Q, the usual labels of the first drone, and every drone's image point in targets.npz, for
    cfkit eval --decode multi."""
    from cfkit.sim.environments import environment_names
    from cfkit.sim.synthetic import MultiConfig, render_multi

    config = MultiConfig(count=count, targets=targets, size=size, seed=seed,
                         environments=tuple(env) if env else tuple(environment_names()),
                         distance_range_m=_pair(distance_range, "--distance-range"), workers=workers)
    _write_generated(out, force, "Q", f"simulated rooms with {config.targets} target drones a frame", config.seed,
                     lambda on_progress: render_multi(config, on_progress))


def _write_generated(out: Path, force: bool, split: str, description: str, seed: int,
                     render: Callable[[Callable[[int, int], None]], GeneratedFrames]) -> None:
    """Render a generated set with a progress bar, write it as a dataset directory, print its counts."""
    from cfkit.cli.common import dataset_lines, progress
    from cfkit.dataset.build import write_generated
    from cfkit.errors import OutputExists

    if out.exists() and not force:  # before rendering, not after (write_frames checks again, under its lock)
        raise OutputExists(out)
    with progress() as bar:
        task = bar.add_task("rendering", total=None, unit="frames")
        frames = render(lambda done, total: bar.update(task, completed=done, total=total))
    result = write_generated(out, frames, split, description, seed, force)
    for line in dataset_lines(result.path):
        typer.echo(line)
    typer.echo(f"wrote {result.path}")


def coverage_table(reports: list):
    """`cfkit sim generate`'s summary: one row per `SequenceReport`."""
    from cfkit.cli.common import summary_table

    result = summary_table("sequence", "room", "exposure", "frames", "in\nview", "image\ncells",
                           "distance\n\\[m]", "LED\non/off")
    for report in reports:
        c = report.coverage
        distance = f"{c['distance_m'][0]:.2f}-{c['distance_m'][1]:.2f}" if c["distance_m"] else "-"
        result.add_row(report.path.name, report.environment, report.exposure, str(report.frames), str(c["visible"]),
                       f"{c['cells_covered']:.0%}", distance, f"{c['led']['on']}/{c['led']['off']}")
    return result


@app.command(epilog="Example: cfkit sim serve --env office --fps 46 --loss 0.1 --latency 5 --camera-drop-every 20")
def serve(
    drones: int = option(SERVE, "drones", "--drones", help="2: observer and target; 1: the observer alone."),
    host: str = option(SERVE, "host", "--host", help="Address to bind (127.0.0.1: this machine only)."),
    base_port: int = port_option(SERVE, "base_port", "--base-port", help="Drone i answers CRTP on "
                            "udp://HOST:<base-port + i> (0 observer, 1 target); 0: free ports."),
    camera_port: int = port_option(SERVE, "camera_port", "--camera-port", help="The AI-deck's CPX stream (0: a free "
                              "port)."),
    mocap_port: int = port_option(SERVE, "mocap_port", "--mocap-port", help="The motion capture's stream (0: a free "
                             "port)."),
    env: str = option(SERVE, "env", "--env", autocompletion=completion.environments,
                      help="Environment name (see `cfkit sim envs`)."),
    seed: int = option(SERVE, "seed", "--seed", help="Seeds the world and the fault draws."),
    fps: float = option(SERVE, "fps", "--fps", help="Camera frame rate, Hz (the AI-deck streams at most ~46 fps)."),
    jpeg: bool = option(SERVE, "camera_jpeg", "--camera-jpeg", help="Stream JPEG frames instead of raw."),
    exposure: str = option(SERVE, "exposure", "--exposure", help="Initial exposure: dark, normal or bright (the "
                           "observer's camera.exposure parameter changes it)."),
    loss: float = option(SERVE, "loss", "--loss", help="Probability that a datagram of the CRTP streams is lost."),
    latency: float = option(SERVE, "latency_ms", "--latency", help="One-way latency added to every CRTP packet, "
                            "ms."),
    camera_drop_every: float = option(SERVE, "camera_drop_every_s", "--camera-drop-every", help="Cut the camera "
                                      "connection mid-frame every so many seconds."),
    mocap_hz: float = option(SERVE, "mocap_hz", "--mocap-hz", help="Motion-capture rate, Hz."),
    mocap_dropout_every: float = option(SERVE, "mocap_dropout_every_s", "--mocap-dropout-every", help="A tracking "
                                        "dropout of one body every so many seconds."),
    mocap_dropout_duration: float = option(SERVE, "mocap_dropout_s", "--mocap-dropout-duration", help="Length of "
                                           "each dropout, s."),
    mocap_frame_loss: float = option(SERVE, "mocap_frame_loss", "--mocap-frame-loss", help="Probability of losing "
                                     "a mocap frame."),
    battery: float = option(SERVE, "battery", "--battery", help="Both drones' state of charge at boot, 0-1."),
    seconds: float = typer.Option(0.0, "--seconds", help="Stop after this long (0: at Ctrl-C)."),
    onboard_model: Path = option(SERVE, "onboard_model", "--onboard-model", help="The observer runs the onboard "
                                 "tracking apps (the int8 network on its GAP8, the C servo core on its STM32) with "
                                 "this integer network: model_int8.bin or a directory holding it (cfkit export's); "
                                 "for cfkit fly-track --mode onboard."),
    gap8_fps: float = option(SERVE, "gap8_fps", "--gap8-fps", help="The simulated GAP8's inference rate with "
                             "--onboard-model, Hz."),
    serial: bool = option(SERVE, "serial", "--serial", help="Also serve each drone on a pseudo-terminal for cflib's "
                          "serial driver: prints a serial:///dev/pts/N URI per drone."),
    gap8_uart: bool = option(SERVE, "gap8_uart", "--gap8-uart", help="With --onboard-model: the GAP8's UART (result "
                             "messages and printf lines) on a pseudo-terminal, for cfkit console."),
) -> None:
    """Serve the simulated drones, camera and motion capture in real time.

    Run the simulated world in real time: CRTP per drone over UDP (and with --serial over a pseudo-terminal; stock
    cflib connects to either), the observer's AI-deck
    streaming CPX frames with the LEDs the target really shows, and motion capture of both drones, with optional
    faults. Prints its endpoints as URIs, then serves until Ctrl-C (or SIGTERM); a server that fails on an error
    it did not expect ends the command (exit code 1)."""
    import signal
    import threading
    import time

    from cfkit.deploy.onboard_cores import load_cores
    from cfkit.sim.serve import ServeConfig
    from cfkit.sim.serve import serve as run_serve

    config = ServeConfig(drones=drones, host=host, base_port=base_port, camera_port=camera_port,
                         mocap_port=mocap_port, env=env, seed=seed, fps=fps, camera_jpeg=jpeg, exposure=exposure,
                         loss=loss, latency_ms=latency, camera_drop_every_s=camera_drop_every, mocap_hz=mocap_hz,
                         mocap_dropout_every_s=mocap_dropout_every, mocap_dropout_s=mocap_dropout_duration,
                         mocap_frame_loss=mocap_frame_loss, battery=battery, onboard_model=onboard_model,
                         gap8_fps=gap8_fps, serial=serial, gap8_uart=gap8_uart, inprocess=False)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with run_serve(config, onboard=load_cores) as sim:
            for line in sim.describe():
                typer.echo(line)
            command = sim.record_command()
            if command:
                typer.echo(f"# record from another shell: {command}")
            typer.echo("ready")
            deadline = time.monotonic() + seconds if seconds > 0 else None
            while not stop.wait(0.2):
                sim.check()  # a server that failed ends the command (exit 1), never left half alive
                if deadline is not None and time.monotonic() > deadline:
                    break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    typer.echo("stopped")


def _pair(text: str, option: str) -> tuple[float, float]:
    """`MIN,MAX` as two floats."""
    try:
        low, high = (float(part) for part in text.split(","))
    except ValueError:
        raise ConfigError(f"{option} takes MIN,MAX (two numbers), got {text!r}") from None
    return low, high
