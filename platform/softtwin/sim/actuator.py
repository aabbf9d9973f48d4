"""The virtual actuator: commanded pressure in, sensor counts and ground truth out.

`VirtualActuator(profile, seed, config)` chains `pressure.PressureModel` (first-order chamber
dynamics and hysteresis), `kinematics.Kinematics` (bending, inextensible layer, obstacle contact)
and `colour_sensor.ColourSensorModel` (RGBC counts). `step(dt_s, commanded_pressure_kpa)` returns a
`SimSample`. `CommandGenerator` makes the live pressure programme: smooth random set points with
random holds, and obstacles that appear and disappear, all deterministic with the seed.

Seeds: the run `seed` drives the sensor noise, the outliers and the command programme (separate
streams, so one does not shift the other). The unit's physics (per-bellow curves, colour
responses) comes from `unit_seed` in the configs and is the same for every run seed, so a network
calibrated on one run's data fits another run of the same unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from softtwin.profiles.profile import RobotProfile
from softtwin.sim.colour_sensor import ColourSensorModel, SensorConfig
from softtwin.sim.kinematics import BendConfig, Kinematics, Obstacle, ObstacleConfig, Shape
from softtwin.sim.loads import Load, LoadConfig, sample_load
from softtwin.sim.pressure import PressureConfig, PressureModel
from softtwin.sim.sensor_effects import SensorEffects, SensorEffectsConfig


@dataclass(frozen=True)
class CommandConfig:
    hold_s: tuple[float, float] = (0.4, 2.5)
    """Random hold time at a set point."""
    ramp_s: tuple[float, float] = (0.3, 1.5)
    """Random duration of the smooth (raised-cosine) move to the next set point."""
    pressure_fraction: tuple[float, float] = (0.0, 1.0)
    """Set points are uniform over this fraction of max_pressure_kpa."""
    obstacle_probability: float = 0.3
    """Chance that an obstacle appears at a new set point (when there is none)."""
    obstacle_hold_s: tuple[float, float] = (2.0, 8.0)
    """How long an obstacle stays."""
    load_probability: float = 0.3
    """Chance that an external load (tip, pinch, push) appears at a new set point (when there is none)."""
    load_hold_s: tuple[float, float] = (1.0, 5.0)
    load_ramp_s: float = 0.4
    """Loads come and go with a raised-cosine ramp of this length (no jumps in the shape)."""


@dataclass(frozen=True)
class SimConfig:
    pressure: PressureConfig = field(default_factory=PressureConfig)
    bend: BendConfig = field(default_factory=BendConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    obstacle: ObstacleConfig = field(default_factory=ObstacleConfig)
    command: CommandConfig = field(default_factory=CommandConfig)
    loads: LoadConfig = field(default_factory=LoadConfig)
    effects: SensorEffectsConfig = field(default_factory=SensorEffectsConfig)
    load_fraction: float = 0.3
    """Share of calibration configurations with an external load (`make_calibration_dataset`)."""
    t0_ns: int = 0
    """Start of the internal clock (used when `step` is not given a `t_ns`)."""

    def for_unit(self, unit_seed: int) -> "SimConfig":
        """The same design, another print: every per-unit property drawn from `unit_seed`."""
        return replace(self, bend=replace(self.bend, unit_seed=int(unit_seed)),
                       sensor=replace(self.sensor, unit_seed=int(unit_seed)))


@dataclass(frozen=True)
class SimSample:
    """One sensor sample of the virtual actuator with its ground truth (base frame, mm, rad)."""

    t_ns: int
    counts: np.ndarray
    """(n_inputs,) uint16 raw counts, sensor-major (`profile.sensors.channel_names`)."""
    markers_mm: np.ndarray
    """(n_markers, 2) ground-truth marker positions; marker 0 is the fixed base marker."""
    bellow_angles_rad: np.ndarray
    """(n_bellows,) bending angle of every bellow (the free pose parameters)."""
    bone_poses: np.ndarray
    """(n_bones, 3) x_mm, y_mm, heading_rad of every profile bone at its rest arc length."""
    contact: bool
    chamber_pressure_kpa: float
    commanded_pressure_kpa: float
    effective_pressure_kpa: float
    outlier: bool = False
    """A sensor outlier (spike or dropped channel) was injected into `counts`."""
    obstacle: Obstacle | None = None
    _shape: Shape | None = field(default=None, repr=False, compare=False)
    load: Load | None = None
    """The external load acting (scaled by its ramp), if any."""
    temperature_c: float = 23.0
    """The sensors' temperature (a state the network does not see)."""
    unit: int = -1
    """The print this sample comes from (`SimConfig.for_unit`'s seed: the bending curves' unit seed)."""

    @property
    def layer_mm(self) -> np.ndarray:
        """(P, 2) dense inextensible-layer curve, base to tip end (computed when first asked for)."""
        return self._shape.layer_mm


@dataclass(frozen=True)
class Command:
    pressure_kpa: float
    obstacle: Obstacle | None
    load: Load | None = None


class CommandGenerator:
    """Smooth random pressure set points and random obstacles, deterministic with the seed."""

    def __init__(self, kinematics: Kinematics, seed: int | np.random.SeedSequence = 0,
                 config: CommandConfig | None = None, obstacle_config: ObstacleConfig | None = None,
                 load_config: LoadConfig | None = None) -> None:
        self.kin = kinematics
        self.config = config or CommandConfig()
        self.obstacle_config = obstacle_config or ObstacleConfig()
        self.rng = np.random.default_rng(seed)
        self.pmax = kinematics.max_pressure_kpa
        self._from = 0.0
        self._to = 0.0
        self._t = 0.0
        self._ramp = 0.0
        self._end = 0.0
        self.obstacle: Obstacle | None = None
        self._obstacle_until = 0.0
        self.load_config = load_config or LoadConfig()
        self._load: Load | None = None
        self._load_t = 0.0
        self._load_until = 0.0
        self._next_segment()

    def _next_segment(self) -> None:
        c = self.config
        self._from = self._to
        lo, hi = c.pressure_fraction
        self._to = float(self.rng.uniform(lo, hi) * self.pmax)
        self._ramp = float(self.rng.uniform(*c.ramp_s))
        self._end = self._ramp + float(self.rng.uniform(*c.hold_s))
        self._t = 0.0
        if self.obstacle is None and self.rng.random() < c.obstacle_probability:
            lo_f, hi_f = self.obstacle_config.hit_fraction
            hit = float(self.rng.uniform(lo_f, hi_f)) * self.pmax
            self.obstacle = self.kin.sample_obstacle(self.rng, hit, self.obstacle_config)
            self._obstacle_until = float(self.rng.uniform(*c.obstacle_hold_s))
        if self._load is None and c.load_probability > 0 and self.rng.random() < c.load_probability:
            a = self.kin.profile.actuator
            self._load = sample_load(self.rng, a.base_length_mm, a.length_mm, self._headings, self.load_config)
            self._load_t = 0.0
            self._load_until = float(self.rng.uniform(*c.load_hold_s))

    def _headings(self, s_mm):
        """Headings of the free shape at the current set point (loads push across the body)."""
        return self.kin.positions_at(self.kin.free_angles(self._to), s_mm)[1][0]

    def _current_load(self, dt_s: float) -> Load | None:
        if self._load is None:
            return None
        self._load_t += dt_s
        ramp = self.config.load_ramp_s
        t, end = self._load_t, self._load_until + 2 * ramp
        if t >= end:
            self._load = None
            return None
        x = min(t, end - t) / ramp if ramp > 0 else 1.0
        return self._load.scaled(0.5 - 0.5 * math.cos(math.pi * min(x, 1.0)))

    def step(self, dt_s: float) -> Command:
        self._t += dt_s
        if self.obstacle is not None:
            self._obstacle_until -= dt_s
            if self._obstacle_until <= 0:
                self.obstacle = None
        while self._t >= self._end:
            over = self._t - self._end
            self._next_segment()
            self._t = over
        x = min(self._t / self._ramp, 1.0) if self._ramp > 0 else 1.0
        w = 0.5 - 0.5 * math.cos(math.pi * x)
        return Command(self._from + (self._to - self._from) * w, self.obstacle, self._current_load(dt_s))


class VirtualActuator:
    """Pressure dynamics + kinematics + colour sensors of one simulated unit."""

    def __init__(self, profile: RobotProfile, seed: int = 0, config: SimConfig | None = None) -> None:
        self.profile = profile
        self.seed = int(seed)
        if config is None:
            # lazy: at module level it fails a fresh import of this module (a cycle)
            from softtwin.sim.profile_config import sim_config
            config = sim_config(profile)
        self.config = cfg = config
        self.kinematics = Kinematics(profile, cfg.bend)
        self.pressure = PressureModel(profile.actuator.max_pressure_kpa, cfg.pressure)
        rod = self.kinematics.rod
        if rod is None:
            self.sensors = ColourSensorModel(profile, self.kinematics.theta_max, cfg.sensor)
        else:
            self.sensors = ColourSensorModel(profile, self.kinematics.theta_max, cfg.sensor, element_s_mm=rod.mid_s,
                                             element_theta_max=rod.preferred(self.kinematics.theta_max),
                                             expand_bellows=rod.preferred)
        noise_ss, cmd_ss, effects_ss = np.random.SeedSequence([self.seed, 0x50F7]).spawn(3)
        self._noise = np.random.default_rng(noise_ss)
        self.effects = SensorEffects(cfg.effects, self.sensors.n_sensors, self.sensors.n_channels,
                                     cfg.sensor.unit_seed, np.random.default_rng(effects_ss))
        self.load: Load | None = None
        self.commands = CommandGenerator(self.kinematics, cmd_ss, cfg.command, cfg.obstacle, cfg.loads)
        self.t_ns = int(cfg.t0_ns)
        self.obstacle: Obstacle | None = None
        self._pending: Obstacle | None | bool = False   # False: nothing pending
        self.shape: Shape = self.kinematics.solve(0.0)

    @property
    def layer_s_mm(self) -> np.ndarray:
        """Arc length of every row of `SimSample.layer_mm` (fixed by the profile)."""
        return self.kinematics.layer.dense_s.copy()

    # ------------------------------------------------------------------ obstacles
    def set_obstacle(self, obstacle: Obstacle | None) -> None:
        """Place (or remove with None) an obstacle. One that the actuator would already penetrate
        is deferred until the actuator is clear of it (obstacles do not teleport the body)."""
        self._pending = obstacle
        self._apply_pending()

    def _apply_pending(self) -> None:
        if self._pending is False:
            return
        ob = self._pending
        if ob is None or ob.clearance1(self.shape.layer_mm) >= 0.0:
            self.obstacle = ob
            self._pending = False

    # ------------------------------------------------------------------ stepping
    def set_load(self, load: Load | None) -> None:
        """Apply (or remove with None) an external load from the next step on (model "rod")."""
        self.load = load

    def step(self, dt_s: float, commanded_pressure_kpa: float, t_ns: int | None = None,
             outlier_rate: float | None = None, clock_ns: Callable[[], int] | None = None) -> SimSample:
        """Advance by `dt_s` at `commanded_pressure_kpa` and take one sensor reading.
        `t_ns` stamps the sample (default: the internal clock, advanced by dt_s); `clock_ns` instead stamps it
        when the reading exists, after the physics and the sensor model, as a host stamps a real board's frame
        on arrival (the simulator's own compute time is no part of a sensor's latency)."""
        chamber, eff = self.pressure.step(dt_s, commanded_pressure_kpa)
        self._apply_pending()
        loads = (self.load,) if self.load is not None and self.kinematics.rod is not None else ()
        self.shape = self.kinematics.solve(eff, self.obstacle, loads)
        counts, outlier = self.sensors.read(self.shape.sensed_angles_rad, self._noise, outlier_rate,
                                            self.effects, dt_s)
        if clock_ns is not None:
            t_ns = clock_ns()
        if t_ns is None:
            self.t_ns += int(round(dt_s * 1e9))
            t_ns = self.t_ns
        else:
            self.t_ns = int(t_ns)
        s = self.shape
        return SimSample(t_ns=int(t_ns), counts=counts, markers_mm=s.markers_mm, bellow_angles_rad=s.angles_rad,
                         bone_poses=s.bone_poses, contact=s.contact,
                         chamber_pressure_kpa=chamber, commanded_pressure_kpa=self.pressure.commanded_kpa,
                         effective_pressure_kpa=eff, outlier=outlier, obstacle=self.obstacle, _shape=s,
                         load=loads[0] if loads else None, temperature_c=self.effects.temperature_c,
                         unit=self.config.bend.unit_seed)

    def step_auto(self, dt_s: float, t_ns: int | None = None, clock_ns: Callable[[], int] | None = None) -> SimSample:
        """One step driven by the built-in `CommandGenerator` (pressure programme and obstacles)."""
        cmd = self.commands.step(dt_s)
        if cmd.obstacle is not self.obstacle and (self._pending is False or cmd.obstacle is not self._pending):
            self.set_obstacle(cmd.obstacle)
        self.load = cmd.load
        return self.step(dt_s, cmd.pressure_kpa, t_ns, clock_ns=clock_ns)
