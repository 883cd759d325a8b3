"""An HM01B0-like monochrome sensor: exposure, gain, vignetting, shot/read/row noise, clipping, tone curve.

The AI-deck's camera is small, noisy and of low dynamic range: lamps and lit LEDs clip at 255 while a dark
drone against a dark curtain sits a few counts above the noise floor. The paper sets one of three exposure
settings per sequence; `EXPOSURES` are those three.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cfkit.exposure import EXPOSURES
from cfkit.geometry.camera import CameraCalibration


@dataclass(frozen=True)
class SensorParams:
    """Photometric constants, in digital numbers (DN) of the 8-bit output.

    Attributes:
        dn_per_radiance_ms: DN produced by radiance 1.0 per ms of exposure at gain 1.
        shot_dn: shot-noise variance per DN of signal (photon noise, before the tone curve).
        read_noise_dn: read-noise standard deviation at gain 1.
        row_noise_dn: standard deviation of per-row offsets (the HM01B0's horizontal banding).
        prnu: pixel-to-pixel gain non-uniformity (fixed pattern), relative.
        vignetting_power: exponent of the cos(theta) falloff towards the image corners.
        gamma: exponent of the output tone curve.
    """

    dn_per_radiance_ms: float = 14.0
    shot_dn: float = 0.3
    read_noise_dn: float = 2.0
    row_noise_dn: float = 1.2
    prnu: float = 0.015
    vignetting_power: float = 2.6
    gamma: float = 0.85


class Sensor:
    """Turns radiance images into 8-bit frames.

    Args:
        calibration: image size and lens, which set the vignetting.
        params: photometric constants.
        seed: seed of this sensor's fixed-pattern noise and noise bank (a property of the chip, not of the
            frame: per-frame randomness comes from the generator passed to `capture`).
    """

    def __init__(self, calibration: CameraCalibration, params: SensorParams | None = None, seed: int = 7):
        self.params = params or SensorParams()
        self.calibration = calibration
        p = self.params
        chip = np.random.default_rng(seed)
        rays = calibration.pixel_rays
        cos_theta = 1.0 / np.sqrt(1.0 + rays[..., 0] ** 2 + rays[..., 1] ** 2)
        vignette = cos_theta**p.vignetting_power
        prnu = 1.0 + p.prnu * chip.standard_normal(vignette.shape)
        flat = (vignette * prnu).astype(np.float32)
        self._gain_maps = [
            (flat * (p.dn_per_radiance_ms * e.exposure_ms * e.gain)).astype(np.float32) for e in EXPOSURES
        ]
        n = calibration.width * calibration.height
        self._pixels = n
        # A bank of unit normals; each frame reads it at a random offset. Drawing 100k normals costs about
        # as much as rendering a frame, reading a slice costs nothing, and frames stay deterministic.
        self._bank = chip.standard_normal(4 * n).astype(np.float32)
        self._lut = np.clip(np.round(255.0 * (np.arange(256) / 255.0) ** p.gamma), 0, 255).astype(np.uint8)

    def capture(self, radiance: np.ndarray, exposure: int, rng: np.random.Generator) -> np.ndarray:
        """Expose, add noise, clip and quantize one frame.

        Args:
            radiance: float32 `(height, width)` scene radiance as the lens delivers it.
            exposure: index into `EXPOSURES`.
            rng: per-frame random source.

        Returns:
            uint8 `(height, width)` frame.
        """
        p = self.params
        gain = EXPOSURES[exposure].gain
        dn = radiance * self._gain_maps[exposure]
        offset = int(rng.integers(0, len(self._bank) - self._pixels))
        noise = self._bank[offset:offset + self._pixels].reshape(dn.shape)
        sigma = np.maximum(dn, 0.0)
        sigma *= p.shot_dn * gain
        sigma += (p.read_noise_dn * gain) ** 2
        np.sqrt(sigma, out=sigma)
        sigma *= noise
        dn += sigma
        dn += (p.row_noise_dn * rng.standard_normal(dn.shape[0]).astype(np.float32) + 0.5)[:, None]
        np.clip(dn, 0.0, 255.0, out=dn)
        return cv2.LUT(dn.astype(np.uint8), self._lut)
