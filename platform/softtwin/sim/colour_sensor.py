"""Raw RGBC counts of the colour sensors from the local bending of the actuator.

Each sensor looks at a colour patch inside its bellow; bending the bellow tilts and compresses the
patch, so the hue it sees turns and the brightness changes. Model, per sensor i:

- local bend: b_i = sum_j w_ij theta_j, w_ij = exp(-((s_i - c_j) / sigma)^2 / 2) over the bellow
  centres c_j (the own bellow weighs 1, its neighbours ~0.1 at the default sigma: cross-talk),
  normalised to u_i = b_i / b_max_i in [0, 1] over the unit's bending range;
- hue h = h0 + span * (u + 0.25 u^2) / 1.25 and intensity I = 1 + beta u - 0.1 u^2;
  R, G, B = I (1 + A cos(h - phi_c)) with phases 120 degrees apart, C = I (1 + 0.05 cos(h - phi_C));
- every channel is mapped affinely so that u in [0, 1] spans its profile range `range_counts`
  without the outer `margin` on each side (typical readings stay inside the ranges);
- shot noise: Gaussian with variance `shot_gain * counts + read_noise^2` (Poisson-like), rounded
  to integer counts and clipped to [0, max_count];
- rare outliers: with probability `outlier_rate` per reading one channel spikes (to 2x to 4x the top of
  its range, or saturated) or drops to 0, always far outside the profile range, so a range check can catch it.

The per-sensor constants (h0, span, beta, phase jitter) come from `unit_seed`: they describe the
unit, not the run, so every run seed sees the same sensor physics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softtwin.profiles.profile import RobotProfile


@dataclass(frozen=True)
class SensorConfig:
    crosstalk_sigma_mm: float = 8.0
    hue_span_rad: float = 1.3
    channel_amplitude: float = 0.6
    intensity_slope: float = 0.35
    margin: float = 0.06
    shot_gain: float = 0.03
    """Variance per count (counts are not photo-electrons: TCS34725 at 50 ms, 60x)."""
    read_noise_counts: float = 1.5
    outlier_rate: float = 0.002
    max_count: int = 65535
    unit_seed: int = 2018
    """The print: small per-sensor deviations of the patch (hue, span, slope, channel phases)."""
    design_seed: int = 2018
    """The design: which colour each sensor's patch starts at (the same for every print)."""
    unit_hue_sd_rad: float = 0.12
    """SD of a print's hue offset from the design (patch moulding and placement)."""
    patch_sigma_mm: float = 5.0
    """Reach of a sensor's patch along the layer when it reads a rod's element turns (Gaussian SD)."""


class ColourSensorModel:
    """Noise-free responses and noisy readings of all sensors of one unit."""

    def __init__(self, profile: RobotProfile, theta_max: np.ndarray, config: SensorConfig | None = None,
                 element_s_mm: np.ndarray | None = None, element_theta_max: np.ndarray | None = None,
                 expand_bellows=None) -> None:
        """`element_s_mm`, `element_theta_max`: read the turns of a rod's elements (midpoints at these arc
        lengths) through a patch of `patch_sigma_mm`, instead of whole bellow angles; `expand_bellows`
        (bellow angles (..., n_bellows) -> element turns) lets `expected` take bellow angles too."""
        self._expand = expand_bellows
        self._n_bellows = profile.actuator.bellows
        self.config = cfg = config or SensorConfig()
        spec = profile.sensors
        a = profile.actuator
        self.n_sensors = spec.count
        self.n_channels = len(spec.channels)
        self.n_inputs = spec.n_inputs
        centres = a.base_length_mm + a.bellow_pitch_mm * (np.arange(a.bellows) + 0.5)
        s = np.asarray(spec.arc_s_mm)[:, None]
        if element_s_mm is not None:
            self.weights = np.exp(-0.5 * ((s - np.asarray(element_s_mm)[None, :]) / cfg.patch_sigma_mm) ** 2)
            theta_max = element_theta_max
        else:
            self.weights = np.exp(-0.5 * ((s - centres[None, :]) / cfg.crosstalk_sigma_mm) ** 2)
        self.weights[self.weights < 1e-4] = 0.0
        self.b_max = self.weights @ np.asarray(theta_max, dtype=np.float64)
        design = np.random.default_rng([cfg.design_seed, 7])
        rng = np.random.default_rng([cfg.unit_seed, 8])
        self.h0 = design.uniform(0, 2 * np.pi, spec.count) + rng.normal(0.0, cfg.unit_hue_sd_rad, spec.count)
        self.span = cfg.hue_span_rad * rng.uniform(0.92, 1.08, spec.count)
        self.beta = cfg.intensity_slope * rng.uniform(0.9, 1.1, spec.count)
        base_phases = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3, 0.7])[: self.n_channels]
        if self.n_channels > 4:
            base_phases = np.linspace(0, 2 * np.pi, self.n_channels, endpoint=False)
        self.phases = base_phases[None, :] + rng.normal(0, 0.05, (spec.count, self.n_channels))
        amp = np.full(self.n_channels, cfg.channel_amplitude)
        if self.n_channels == 4 and spec.channels[3].lower() == "c":
            amp[3] = 0.05
        self.amplitude = amp
        lo_hi = np.asarray(spec.range_counts, dtype=np.float64).reshape(spec.count, self.n_channels, 2)
        # affine map of each channel: u in [0, 1] -> [lo + m w, hi - m w]
        grid = np.linspace(0.0, 1.0, 401)
        raw = self._raw(np.repeat(grid[:, None], spec.count, axis=1))  # (G, S, C)
        rmin, rmax = raw.min(axis=0), raw.max(axis=0)
        lo, hi = lo_hi[..., 0], lo_hi[..., 1]
        w = hi - lo
        self.out_lo = lo + cfg.margin * w
        self.scale = (w * (1 - 2 * cfg.margin)) / np.maximum(rmax - rmin, 1e-12)
        self.raw_min = rmin
        self.range_lo, self.range_hi = lo.reshape(-1), hi.reshape(-1)
        # the same constants as Python lists, for the scalar path of `read` (one sample at 100 Hz)
        self._rows = [([(j, w) for j, w in enumerate(wr) if w != 0.0], bm, h0, sp, be,
                       list(zip(ph, self.amplitude.tolist(), lo_, sc, rm)))
                      for wr, bm, h0, sp, be, ph, lo_, sc, rm in zip(
                          self.weights.tolist(), self.b_max.tolist(), self.h0.tolist(), self.span.tolist(),
                          self.beta.tolist(), self.phases.tolist(), self.out_lo.tolist(), self.scale.tolist(),
                          self.raw_min.tolist())]

    def _raw(self, u: np.ndarray) -> np.ndarray:
        """U (..., S) -> raw response (..., S, C)."""
        h = self.h0 + self.span * (u + 0.25 * u * u) / 1.25
        inten = 1.0 + self.beta * u - 0.1 * u * u
        return inten[..., None] * (1.0 + self.amplitude * np.cos(h[..., None] - self.phases))

    def local_bend(self, angles: np.ndarray) -> np.ndarray:
        """Bellow angles (..., n_bellows) (or a rod's element turns) -> normalised local bend u (..., n_sensors)."""
        angles = np.asarray(angles, dtype=np.float64)
        if self._expand is not None and angles.shape[-1] == self._n_bellows != self.weights.shape[1]:
            angles = self._expand(angles)
        return angles @ self.weights.T / self.b_max

    def expected(self, angles: np.ndarray) -> np.ndarray:
        """Noise-free counts (..., n_inputs), sensor-major."""
        u = self.local_bend(angles)
        counts = self.out_lo + self.scale * (self._raw(u) - self.raw_min)
        return counts.reshape(*counts.shape[:-2], self.n_inputs)

    def _expected1(self, angles) -> list[float]:
        """`expected` of one angle vector, in scalar math (the same numbers)."""
        return self._counts1(self._bend1(angles))

    def _bend1(self, angles) -> list[float]:
        """`local_bend` of one angle vector, in scalar math."""
        out = []
        for weights, b_max, *_ in self._rows:
            u = 0.0
            for j, w in weights:
                u += angles[j] * w
            out.append(u / b_max)
        return out

    def _counts1(self, bends: list[float]) -> list[float]:
        """Noise-free counts from the local bend of every sensor, in scalar math."""
        out = []
        cos = math.cos
        for u, (weights, b_max, h0, span, beta, channels) in zip(bends, self._rows):
            uu = u * u
            h = h0 + span * (u + 0.25 * uu) / 1.25
            inten = 1.0 + beta * u - 0.1 * uu
            for phase, amp, lo, scale, raw_min in channels:
                out.append(lo + scale * (inten * (1.0 + amp * cos(h - phase)) - raw_min))
        return out

    def _spike(self, value: float, j: int, rng: np.random.Generator) -> float:
        """A spike: 2x to 4x the reading, at least twice the top of the channel's range, or saturated."""
        return float(min(self.config.max_count, max(value, 2.0 * self.range_hi[j]) * rng.uniform(1.0, 2.0)))

    def read(self, angles: np.ndarray, rng: np.random.Generator, outlier_rate: float | None = None,
             effects=None, dt_s: float = 0.0) -> tuple[np.ndarray, bool]:
        """One noisy reading of all sensors: (counts uint16 (n_inputs,), outlier injected).
        `effects` (a `sensor_effects.SensorEffects`), advanced by `dt_s`, adds what silicone and light do."""
        cfg = self.config
        if isinstance(angles, np.ndarray):
            angles = angles.tolist()
        gain, var0, top = cfg.shot_gain, cfg.read_noise_counts ** 2, cfg.max_count
        if effects is None:
            mean = self._expected1(angles)
        else:
            effects.advance(dt_s)
            mean = effects.optical(self._counts1(effects.material(self._bend1(angles), dt_s)))
        x = [float(round(m + math.sqrt(gain * (m if m > 0.0 else 0.0) + var0) * z))
             for m, z in zip(mean, rng.standard_normal(len(mean)).tolist())]
        if effects is not None:
            x = [float(round(v)) for v in effects.adc(x)]
        rate = cfg.outlier_rate if outlier_rate is None else outlier_rate
        outlier = False
        if rate > 0 and rng.random() < rate:
            outlier = True
            j = int(rng.integers(self.n_inputs))
            x[j] = 0.0 if rng.random() < 0.5 else self._spike(x[j], j, rng)
        return np.array([0.0 if v < 0.0 else (top if v > top else v) for v in x], dtype=np.uint16), outlier

    def read_batch(self, angles: np.ndarray, rng: np.random.Generator, outlier_rate: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Readings for a batch (B, n_bellows): counts (B, n_inputs) uint16, outlier flags (B,)."""
        cfg = self.config
        mean = self.expected(angles)
        sd = np.sqrt(cfg.shot_gain * np.maximum(mean, 0.0) + cfg.read_noise_counts ** 2)
        x = np.rint(mean + sd * rng.standard_normal(mean.shape))
        rate = cfg.outlier_rate if outlier_rate is None else outlier_rate
        flags = rng.random(len(x)) < rate
        for b in np.flatnonzero(flags):
            j = int(rng.integers(self.n_inputs))
            x[b, j] = 0.0 if rng.random() < 0.5 else self._spike(x[b, j], j, rng)
        return np.clip(x, 0, cfg.max_count).astype(np.uint16), flags
