"""Tracking by detection: a constant-velocity Kalman filter on the target's image point, the Python twin of
`firmware_app/stm32/core/cfk_track.c`, float32 throughout in the same order of operations (numpy float32
scalars here, `float` there), so the two agree bit for bit on the shared vectors
(`firmware_app/stm32/test_vectors/track.json`).

The state is the target's image point and its velocity, `(u, v, du/dt, dv/dt)` in px and px/s, with white-noise
acceleration of spectral density `q` on each axis and the network's peak as the measurement `(u, v)`, noise
`r` px on each axis. Both axes have the same model, the measurement noise is diagonal and the filter starts
uncorrelated, so the 4 x 4 covariance stays block-diagonal: the filter is two independent 2-state filters
(position, velocity) that share the gate. Per axis, for a step of `dt` s:

    predict   p += dt v;  P00 += dt (2 P01 + dt P11) + q dt^3 / 3;  P01 += dt P11 + q dt^2 / 2;  P11 += q dt
    update    y = z - p, S = P00 + r^2, K = (P00, P01) / S;  p += K0 y, v += K1 y;  P -= K (P00, P01)

Gate: the squared Mahalanobis distance of the innovation, `y_u^2 / S_u + y_v^2 / S_v`, at most the chi-square
quantile (5.99: 95 % for 2 degrees of freedom). The track's life:

- no track: a confident peak starts a tentative one at it (velocity 0, `init_speed_px_per_s` uncertain);
- tentative: each confident peak inside its gate counts; one beyond the gate starts it again there; an
  unconfident frame ends it. `confirm_frames` (N) persistent peaks in a row confirm it;
- confirmed: a confident peak inside the gate updates it; an unconfident frame (coasted) or a peak beyond the
  gate (rejected) only predicts, and is a miss; `max_misses` (K) misses in a row drop it.

Times are integer milliseconds of a wrapping 32-bit clock, as on the STM32.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

F32 = np.float32
_MS_TO_S = F32(0.001)
_TWO, _THREE = F32(2.0), F32(3.0)
CHI2_95_2DOF = 5.99  # chi-square 0.95 quantile, 2 degrees of freedom
MIN_NOISE_PX = 1.0  # floor of a measured noise: a network exact on its held-out frames is not exact in flight
MAD_TO_STD = 1.4826  # a normal distribution's standard deviation per median absolute deviation
OUTLIER_SIGMAS = 3.0  # residuals further than this from the median, in rough standard deviations, are gross
ACCEL_PSD_PX2_PER_S3 = 30000.0  # `TrackerParams` default: matched to flown tracks (docs/fly-track.md)


class Outcome(IntEnum):
    """What one frame did to the track (the C core's `cfk_track_outcome_t`)."""

    IDLE = 0  # no track, and the peak was not confident
    ACQUIRING = 1  # the peak fed a tentative track, not yet confirmed
    ACCEPTED = 2  # the confirmed track took the peak (also the frame that confirms it)
    COASTED = 3  # confirmed; the peak was not confident: predicted only, a miss
    REJECTED = 4  # confirmed; a confident peak beyond the gate: predicted only, a miss
    DROPPED = 5  # the K-th miss in a row: the track is gone


class Status(IntEnum):
    """The track (the C core's `cfk_track_status_t`)."""

    NONE = 0
    TENTATIVE = 1
    CONFIRMED = 2


@dataclass(frozen=True, kw_only=True)
class TrackerParams:
    """The filter's noise model, gate and track life.

    Attributes:
        meas_noise_px: standard deviation of the network's peak about the target, each axis, px. The default is
            a constant for the 320 x 320 frame (a 96-px network's 8-px output cells are 27 px there);
            `noise_from_residuals` measures it on a run's held-out frames.
        accel_psd_px2_per_s3: spectral density of the white-noise acceleration of the image point, px^2/s^3
            (the velocity's variance grows by this per second).
        init_speed_px_per_s: standard deviation of the velocity of a new track, px/s.
        gate_chi2: innovations with a squared Mahalanobis distance above this are rejected (5.99: 95 %, 2 dof).
        max_misses: K, a confirmed track is dropped after this many misses in a row.
        confirm_frames: N, a track is confirmed (first acquired or re-acquired) after this many confident
            peaks in a row, each inside the gate of the one before.
    """

    meas_noise_px: float = 10.0
    accel_psd_px2_per_s3: float = ACCEL_PSD_PX2_PER_S3
    init_speed_px_per_s: float = 100.0
    gate_chi2: float = CHI2_95_2DOF
    max_misses: int = 5
    confirm_frames: int = 3

    def __post_init__(self) -> None:
        if not (self.meas_noise_px > 0 and self.accel_psd_px2_per_s3 >= 0 and self.init_speed_px_per_s >= 0
                and self.gate_chi2 > 0):
            raise ValueError(f"tracker noise and gate must be positive: {self}")
        if self.max_misses < 1 or self.confirm_frames < 1:
            raise ValueError(f"max_misses and confirm_frames must be at least 1: {self}")


def noise_from_residuals(err_px: np.ndarray) -> float:
    """The measurement noise of a network from its residuals, leaving out its gross errors (the gate is there to
    reject those, they must not widen it): per axis a first estimate from the median absolute deviation, then
    the standard deviation of the residuals within `OUTLIER_SIGMAS` of it on both axes; the root mean square of
    the two axes, at least `MIN_NOISE_PX`.

    Args:
        err_px: `(n, 2)` predicted minus true image points, px of the camera frame.

    Returns:
        `TrackerParams.meas_noise_px`, px.

    Raises:
        ValueError: no residuals.
    """
    err = np.asarray(err_px, np.float64).reshape(-1, 2)
    if len(err) == 0:
        raise ValueError("no residuals to measure the noise on")
    off = np.abs(err - np.median(err, axis=0))
    rough = np.maximum(MAD_TO_STD * np.median(off, axis=0), MIN_NOISE_PX)
    std = err[np.all(off <= OUTLIER_SIGMAS * rough, axis=1)].std(axis=0)
    return max(float(np.sqrt(np.mean(std**2))), MIN_NOISE_PX)


def _gate_distance(yu: np.float32, su: np.float32, yv: np.float32, sv: np.float32) -> np.float32:
    """The squared Mahalanobis distance of innovations `(yu, yv)` with variances `(su, sv)`: what the gate bounds."""
    return yu * yu / su + yv * yv / sv


class _Axis:
    """One axis of the filter: position (px), velocity (px/s) and their covariance, float32."""

    __slots__ = ("p", "p00", "p01", "p11", "v")

    def __init__(self, position: np.float32, var_position: np.float32, var_velocity: np.float32):
        self.p, self.v = position, F32(0.0)
        self.p00, self.p01, self.p11 = var_position, F32(0.0), var_velocity

    def ahead(self, dt: np.float32, q: np.float32) -> tuple[np.float32, np.float32]:
        """The position and its variance `dt` s ahead, as `predict` makes them."""
        return self.p + dt * self.v, self.p00 + dt * (self.p01 + self.p01 + dt * self.p11) + q * (dt * dt) * dt / _THREE

    def predict(self, dt: np.float32, q: np.float32) -> None:
        dt2 = dt * dt
        self.p, self.p00 = self.ahead(dt, q)
        self.p01 = self.p01 + dt * self.p11 + q * dt2 / _TWO
        self.p11 = self.p11 + q * dt

    def update(self, y: np.float32, s: np.float32) -> None:
        k0 = self.p00 / s
        k1 = self.p01 / s
        self.p = self.p + k0 * y
        self.v = self.v + k1 * y
        self.p11 = self.p11 - k1 * self.p01
        self.p01 = self.p01 - k0 * self.p01
        self.p00 = self.p00 - k0 * self.p00


class TargetTracker:
    """The filter and the track's life (see the module docstring); one `step` per network result.

    Args:
        params: noise model, gate, K and N.
    """

    def __init__(self, params: TrackerParams | None = None):
        self.params = params or TrackerParams()
        p = self.params
        self._r2 = F32(p.meas_noise_px) * F32(p.meas_noise_px)
        self._s2 = F32(p.init_speed_px_per_s) * F32(p.init_speed_px_per_s)
        self._q = F32(p.accel_psd_px2_per_s3)
        self._gate = F32(p.gate_chi2)
        self.reset()

    def reset(self) -> None:
        """No track."""
        self.status = Status.NONE
        self.hits = 0  # confident peaks in a row of a tentative track
        self.misses = 0  # misses in a row of a confirmed track
        self.last_ms = 0
        self.d2 = F32(0.0)  # squared Mahalanobis distance of the newest gated peak
        self.lost = False  # a track was dropped since the reset: `position` is where it was last
        self._axes = (_Axis(F32(0.0), self._r2, self._s2), _Axis(F32(0.0), self._r2, self._s2))

    @property
    def confirmed(self) -> bool:
        """A confirmed track exists (it may be coasting)."""
        return self.status == Status.CONFIRMED

    @property
    def position(self) -> tuple[float, float]:
        """The filter's image point `(u, v)`, px, at the time of the newest frame."""
        return float(self._axes[0].p), float(self._axes[1].p)

    @property
    def velocity(self) -> tuple[float, float]:
        """The filter's image velocity `(du/dt, dv/dt)`, px/s."""
        return float(self._axes[0].v), float(self._axes[1].v)

    def covariance(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Per axis `(P00, P01, P11)`: px^2, px^2/s, px^2/s^2."""
        return tuple((float(a.p00), float(a.p01), float(a.p11)) for a in self._axes)

    def _start(self, time_ms: int, u: np.float32, v: np.float32) -> Outcome:
        self._axes = (_Axis(u, self._r2, self._s2), _Axis(v, self._r2, self._s2))
        self.last_ms, self.hits, self.misses = time_ms, 1, 0
        if self.hits >= self.params.confirm_frames:
            self.status = Status.CONFIRMED
            return Outcome.ACCEPTED
        self.status = Status.TENTATIVE
        return Outcome.ACQUIRING

    def _miss(self, outcome: Outcome) -> Outcome:
        self.misses += 1
        if self.misses >= self.params.max_misses:
            self.status = Status.NONE
            self.lost = True
            return Outcome.DROPPED
        return outcome

    def nearest(self, time_ms: int, points: list[tuple[float, float]]) -> int | None:
        """Which of several peaks of one frame continues the track: the index of the one nearest the filter's
        prediction at `time_ms` by the gate's distance (`y_u^2 / S_u + y_v^2 / S_v`); with no track, after one
        was dropped, the one nearest (in pixels) where it was last, so it is re-acquired there; None before any
        track or without points. The filter does not change; `step` then gates the chosen peak as any other.
        (Ground mode only: the GAP8 sends one peak a frame, so the C core has no twin of this.)"""
        if not points or (self.status == Status.NONE and not self.lost):
            return None
        if self.status == Status.NONE:
            u0, v0 = self.position
            return int(np.argmin([(u - u0) ** 2 + (v - v0) ** 2 for u, v in points]))
        dt = self._since_last(time_ms & 0xFFFFFFFF)
        (pu, pu00), (pv, pv00) = (axis.ahead(dt, self._q) for axis in self._axes)
        su, sv = pu00 + self._r2, pv00 + self._r2
        return int(np.argmin([_gate_distance(F32(u) - pu, su, F32(v) - pv, sv) for u, v in points]))

    def _since_last(self, time_ms: int) -> np.float32:
        """Seconds from the newest frame to `time_ms` on the wrapping millisecond clock."""
        return F32((time_ms - self.last_ms) & 0xFFFFFFFF) * _MS_TO_S

    def step(self, time_ms: int, u_px: float, v_px: float, confident: bool) -> Outcome:
        """Take one network result.

        Args:
            time_ms: when it arrived, ms of a wrapping 32-bit clock.
            u_px: the peak's column, px.
            v_px: the peak's row, px.
            confident: its confidence reached the servo's threshold.

        Returns:
            What it did to the track.
        """
        time_ms &= 0xFFFFFFFF
        u, v = F32(u_px), F32(v_px)
        if self.status == Status.NONE:
            return self._start(time_ms, u, v) if confident else Outcome.IDLE
        dt = self._since_last(time_ms)
        self.last_ms = time_ms
        for axis in self._axes:
            axis.predict(dt, self._q)
        if not confident:
            if self.status == Status.TENTATIVE:  # the peak did not persist
                self.status = Status.NONE
                return Outcome.IDLE
            return self._miss(Outcome.COASTED)
        au, av = self._axes
        yu, yv = u - au.p, v - av.p
        su, sv = au.p00 + self._r2, av.p00 + self._r2
        self.d2 = _gate_distance(yu, su, yv, sv)
        if self.d2 > self._gate:
            if self.status == Status.TENTATIVE:  # not the same peak: start again from this one
                return self._start(time_ms, u, v)
            return self._miss(Outcome.REJECTED)
        au.update(yu, su)
        av.update(yv, sv)
        if self.status == Status.TENTATIVE:
            self.hits += 1
            if self.hits < self.params.confirm_frames:
                return Outcome.ACQUIRING
            self.status = Status.CONFIRMED
        self.misses = 0
        return Outcome.ACCEPTED
