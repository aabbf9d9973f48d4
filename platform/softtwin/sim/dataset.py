"""Calibration datasets from the virtual actuator (format: `softtwin.model.dataset`).

N random static configurations, like the 2018 calibration set: for each, a random pressure set
point (uniform over the pressure range), with probability `obstacle_fraction` a random obstacle
that the actuator meets below that pressure (so it is in contact), the dynamics settled for
`settle_s`, then one sensor reading. The actuator's state carries over from one configuration to
the next, so the hysteresis branch varies as it would on a real bench.

A calibration rig re-reads a sample whose counts are out of range, so by default the dataset
holds no outliers (`outlier_rate=0.0`); the shot noise is the live one.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from softtwin.model.dataset import Dataset, save_dataset
from softtwin.profiles.profile import RobotProfile
from softtwin.sim.actuator import SimConfig, VirtualActuator
from softtwin.sim.loads import sample_load
from softtwin.sim.profile_config import sim_config


def marker_target_names(profile: RobotProfile) -> list[str]:
    axes = "xyz"[: profile.markers.dims]
    return [f"m{i}.{a}" for i in range(profile.markers.count) for a in axes]


def pose_target_names(profile: RobotProfile) -> list[str]:
    """The free pose parameters: the bending angle of every bellow (`bellow_k.rz_rad`)."""
    return [f"bellow_{k + 1}.rz_rad" for k in range(profile.actuator.bellows)]


def make_calibration_dataset(profile: RobotProfile, n: int = 1000, seed: int = 0, obstacle_fraction: float = 0.3,
                             config: SimConfig | None = None, settle_s: float = 1.0,
                             outlier_rate: float = 0.0, progress=None, load_fraction: float | None = None,
                             unit: int | None = None, shapes_out: list | None = None) -> Dataset:
    """`progress(i, n)` is called after every configuration when given (e.g. a tqdm update).
    `load_fraction` (default `config.load_fraction`) of the configurations carry a random external
    load; `unit` draws another print of the design (`SimConfig.for_unit`). `shapes_out`, a list, gets
    every configuration's `Shape` (dense truth curve, loads) appended, for scoring between markers."""
    if n < 1:
        raise ValueError("n must be >= 1")
    if not 0.0 <= obstacle_fraction <= 1.0:
        raise ValueError("obstacle_fraction must be in [0, 1]")
    t0 = time.perf_counter()
    if config is None:
        config = sim_config(profile)
    if unit is not None:
        config = config.for_unit(unit)
    act = VirtualActuator(profile, seed=seed, config=config)
    kin = act.kinematics
    cfg = act.config
    load_fraction = cfg.load_fraction if load_fraction is None else float(load_fraction)
    if not 0.0 <= load_fraction <= 1.0:
        raise ValueError("load_fraction must be in [0, 1]")
    a = profile.actuator
    n_loads = n_redrawn = 0
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDA7A]))
    pmax = profile.actuator.max_pressure_kpa
    n_in = profile.sensors.n_inputs
    inputs = np.empty((n, n_in))
    dims = profile.markers.dims
    targets = np.zeros((n, profile.markers.count * dims))
    poses = np.empty((n, profile.actuator.bellows))
    contact = np.zeros(n, dtype=bool)
    n_obstacles = 0
    for i in range(n):
        p_cmd = float(rng.uniform(0.0, pmax))
        _, eff = act.pressure.step(settle_s, p_cmd)
        for _ in range(10):           # a jam the rod solver cannot resolve is drawn again (a rig re-poses it)
            obstacle = None
            if rng.random() < obstacle_fraction and eff > 0:
                lo, hi = cfg.obstacle.hit_fraction
                obstacle = kin.sample_obstacle(rng, eff * float(rng.uniform(lo, hi)), cfg.obstacle)
            loads = ()
            if kin.rod is not None and rng.random() < load_fraction:
                free = kin.free_angles(eff)
                loads = (sample_load(rng, a.base_length_mm, a.length_mm,
                                     lambda s, free=free: kin.positions_at(free, s)[1][0], cfg.loads),)
            shape = kin.solve(eff, obstacle, loads)
            if shape.converged:
                break
            n_redrawn += 1
        n_obstacles += obstacle is not None
        n_loads += bool(loads)
        counts, _ = act.sensors.read(shape.sensed_angles_rad, act._noise, outlier_rate, act.effects, settle_s)
        if shapes_out is not None:
            shapes_out.append(shape)
        inputs[i] = counts
        targets[i].reshape(-1, dims)[:, :2] = shape.markers_mm     # planar: z = 0 for 3D markers
        poses[i] = shape.angles_rad
        contact[i] = shape.contact
        if progress is not None:
            progress(i + 1, n)
    meta = {"generator": "softtwin.sim.dataset.make_calibration_dataset", "profile": profile.name,
            "robot_id": profile.robot_id, "seed": int(seed), "n": int(n), "obstacle_fraction": obstacle_fraction,
            "obstacles": int(n_obstacles), "contacts": int(contact.sum()), "settle_s": settle_s,
            "outlier_rate": outlier_rate, "unit_seed": cfg.bend.unit_seed, "sensor_unit_seed": cfg.sensor.unit_seed,
            "bend_model": cfg.bend.model, "load_fraction": load_fraction, "loads": int(n_loads),
            "redrawn": int(n_redrawn),
            "marker_s_mm": [round(float(v), 4) for v in kin.measured_marker_s_mm],
            "units": {"inputs": "counts", "targets": "mm", "pose_targets": "rad"},
            "frame": "robot base frame: x along the actuator at rest, y toward the bending side",
            "generation_s": round(time.perf_counter() - t0, 3)}
    return Dataset(inputs=inputs, targets=targets, input_names=tuple(profile.sensors.channel_names),
                   target_names=tuple(marker_target_names(profile)), pose_targets=poses,
                   pose_names=tuple(pose_target_names(profile)), contact=contact, meta=meta)


def write_calibration_dataset(path: str | Path, profile: RobotProfile, n: int = 1000, seed: int = 0,
                              obstacle_fraction: float = 0.3, **kwargs) -> Dataset:
    ds = make_calibration_dataset(profile, n=n, seed=seed, obstacle_fraction=obstacle_fraction, **kwargs)
    save_dataset(Path(path), ds)
    return ds
