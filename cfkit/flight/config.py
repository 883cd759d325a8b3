"""`FlightConfig`: the links, safety limits and output of every two-drone flight, checked before anything opens.

Also the two roles (`ROLES`) and the parsers of the `--bodies` and `--geofence` options.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from cfkit.errors import ConfigError
from cfkit.exposure import exposure_index

ROLES = ("target", "observer")
MAX_DURATION_S = 3600.0


def parse_bodies(text: str) -> dict[str, str]:
    """`target=NAME,observer=NAME` -> `{"target": NAME, "observer": NAME}` (either may be left out: its role).

    Raises:
        ConfigError: an unknown role, an empty name, or a name used twice.
    """
    bodies = {role: role for role in ROLES}
    for item in filter(None, (part.strip() for part in text.split(","))):
        role, sep, name = item.partition("=")
        role, name = role.strip(), name.strip()
        if not sep or role not in ROLES or not name:
            raise ConfigError(f"--bodies {text!r}: expected target=NAME,observer=NAME, got {item!r}")
        bodies[role] = name
    if bodies["target"] == bodies["observer"]:
        raise ConfigError(f"--bodies {text!r}: the target and the observer need different rigid bodies")
    return bodies


def parse_geofence(text: str) -> tuple[float, float, float, float, float, float]:
    """`xmin,ymin,zmin,xmax,ymax,zmax` (metres, world frame) -> a 6-tuple.

    Raises:
        ConfigError: not six numbers, or a minimum not below its maximum.
    """
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--geofence {text!r}: expected six numbers xmin,ymin,zmin,xmax,ymax,zmax (m)")
    if any(values[i] >= values[i + 3] for i in range(3)):
        raise ConfigError(f"--geofence {text!r}: each minimum must be below its maximum")
    return values  # type: ignore[return-value]


@dataclass(frozen=True, kw_only=True)
class FlightConfig:
    """What every two-drone flight (`cfkit record`, `cfkit fly-track`) needs: links, safety limits, output.

    Attributes:
        target: the target drone's cflib URI (`radio://0/80/2M/E7E7E7E702`, `udp://127.0.0.1:19851`, ...).
        observer: the observer drone's cflib URI (it carries the AI-deck).
        camera: the AI-deck's stream, `tcp://HOST[:PORT]` (empty only where a flight says it needs no camera).
        mocap: the motion capture (`vicon://HOST`, ..., `sim://HOST:PORT`; see `cfkit.io.uris`).
        out: the MCAP file to write (never overwritten).
        bodies: role -> rigid-body name in the motion-capture system.
        geofence: `(xmin, ymin, zmin, xmax, ymax, zmax)` in m, world frame; None: the simulated room's flight
            volume (only with the simulator's `sim://` motion capture).
        simulated: mark the recording as simulated; None: when the motion capture is `sim://` or a drone is
            `simlink://`.
        calibration: camera calibration file (YAML/JSON); None: the nominal AI-deck calibration.
        environment: name of the room or lab for the metadata; empty: the simulated room's name, if any.
        exposure: exposure setting to use and record: a name of `cfkit.exposure.EXPOSURES` or its index (set on a camera
            that has a `camera.exposure` parameter, only recorded otherwise); None: the camera's (or "unknown").
        setpoint_hz: rate of the streamed setpoints, Hz (the firmware levels out after 0.5 s without one).
        connect_timeout_s: per link, s.
        takeoff_speed_m_s: climb rate of the takeoff, m/s.
        approach_speed_m_s: speed of the move from the takeoff point to the flight's start, m/s.
        land_speed_m_s: descent rate of the landing, m/s.
        min_takeoff_battery_v: refuse to take off below this battery voltage (motors off), V.
        low_battery_v: land when a battery stays below this in flight (under load), V.
        low_battery_for_s: for this long, s (voltage dips under load are not a low battery).
        tracking_timeout_s: land when a drone is not tracked for this long, s.
        telemetry_timeout_s: land when a drone sends no state for this long, s.
        geofence_tolerance_m: how far outside the geofence a drone may stray before both land, m.
        land_timeout_s: after the landing's own duration, how long to wait for the drones to be down, s.
        fsync: fsync the file every second (survives a power loss).
        options: the command's effective options (`cfkit.cli.config.effective_config`), each value as JSON text;
            recorded as the file's `cfkit.config` metadata record when not empty.
    """

    target: str
    observer: str
    camera: str
    mocap: str
    out: Path
    bodies: dict[str, str] = field(default_factory=lambda: {role: role for role in ROLES})
    geofence: tuple[float, float, float, float, float, float] | None = None
    simulated: bool | None = None
    calibration: Path | None = None
    environment: str = ""
    exposure: str | None = None
    setpoint_hz: float = 20.0
    connect_timeout_s: float = 10.0
    takeoff_speed_m_s: float = 0.4
    approach_speed_m_s: float = 0.4
    land_speed_m_s: float = 0.4
    min_takeoff_battery_v: float = 3.6
    low_battery_v: float = 3.1
    low_battery_for_s: float = 1.0
    tracking_timeout_s: float = 0.5
    telemetry_timeout_s: float = 1.5
    geofence_tolerance_m: float = 0.2
    land_timeout_s: float = 4.0
    fsync: bool = True
    options: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        if self.calibration is not None:
            object.__setattr__(self, "calibration", Path(self.calibration))
        for name in ("target", "observer", "camera", "mocap"):
            value = getattr(self, name)
            if name in self.optional_links() and value in (None, ""):
                object.__setattr__(self, name, "")
                continue
            if not isinstance(value, str) or not value.strip():
                raise ConfigError(f"--{name} is required (a URI)")
        if self.target.strip() == self.observer.strip():
            raise ConfigError(f"--target and --observer are the same drone ({self.target})")
        if self.out.suffix.lower() != ".mcap":
            raise ConfigError(f"--out {self.out}: expected a file ending in .mcap")
        if self.exposure is not None:
            exposure_index(self.exposure)
        if set(self.bodies) != set(ROLES) or not all(self.bodies.values()):
            raise ConfigError(f"bodies must name a rigid body for each of {', '.join(ROLES)}, got {self.bodies}")
        if self.geofence is not None:
            parse_geofence(",".join(str(v) for v in self.geofence))
        elif not self.mocap.strip().startswith("sim://"):
            raise ConfigError("--geofence xmin,ymin,zmin,xmax,ymax,zmax is required with a real motion-capture "
                              f"system ({self.mocap}); only the simulator's sim:// stream says where its room is")
        if not 10.0 <= self.setpoint_hz <= 100.0:
            raise ConfigError(f"setpoint rate must be within 10-100 Hz, got {self.setpoint_hz}")
        positive = ("connect_timeout_s", "takeoff_speed_m_s", "approach_speed_m_s", "land_speed_m_s",
                    "tracking_timeout_s", "telemetry_timeout_s", "land_timeout_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.low_battery_for_s >= 0 or not self.geofence_tolerance_m >= 0:
            raise ConfigError("low_battery_for_s and geofence_tolerance_m must not be negative")

    def optional_links(self) -> tuple[str, ...]:
        """Links this flight may go without (e.g. the camera of an onboard tracking flight); none by default."""
        return ()

    @property
    def is_simulated(self) -> bool:
        """Whether the recording is marked simulated (`simulated`, or guessed from the URIs)."""
        if self.simulated is not None:
            return self.simulated
        return self.mocap.startswith("sim://") or any(uri.startswith("simlink://")
                                                     for uri in (self.target, self.observer))

    def uri(self, role: str) -> str:
        """The URI of a drone by role."""
        return {"target": self.target, "observer": self.observer}[role]
