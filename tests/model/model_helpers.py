"""Helpers of the network tests (imported by name, so unique): paths, the 2018 formula, synthetic data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from softtwin.model.dataset import Dataset

FIXTURE_JSON = Path(__file__).resolve().parents[1] / "data" / "model" / "ffnn-16-10-12.json"
SHARED_2018 = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "softgripper-2018"

INPUT_NAMES = tuple(f"s{i}.{c}" for i in range(4) for c in "rgbc")
MARKER_NAMES = tuple(f"m{i}.{a}" for i in range(6) for a in "xy")


def published_formula(d: dict, x: np.ndarray) -> np.ndarray:
    """The 2018 formula straight from the JSON, independent of softtwin.model: x (N, 16) -> (N, 12)."""
    xo = np.array(d["input"]["xoffset"])
    g = np.array(d["input"]["gain"])
    ymin = float(d["input"]["ymin"])
    out = []
    for row in np.atleast_2d(x):
        xp = (row - xo) * g + ymin
        a1 = np.tanh(np.array(d["b1"]) + np.array(d["IW1_1"]) @ xp)
        a2 = np.array(d["b2"]) + np.array(d["LW2_1"]) @ a1
        out.append((a2 - float(d["output"]["ymin"])) / np.array(d["output"]["gain"])
                   + np.array(d["output"]["xoffset"]))
    return np.array(out)


def input_ranges(d: dict) -> np.ndarray:
    xo = np.array(d["input"]["xoffset"])
    return np.stack([xo, xo + 2.0 / np.array(d["input"]["gain"])], axis=1)


def synthetic_actuator(n: int, seed: int = 0, noise: float = 0.002):
    """Sensor counts and 6 planar markers (mm) from a 3-D latent state, smooth and nonlinear.

    Marker 0 is fixed at the origin (a constant target pair), like the base marker of the profile.
    Returns (inputs (n, 16), markers (n, 12), pose (n, 3): tip x, y in mm and tip angle in rad, contact).
    """
    rng = np.random.default_rng(seed)
    gen = np.random.default_rng(1234)           # the "sensor physics" is the same for every seed
    z = rng.uniform(0, 1, (n, 3))
    a = gen.normal(0, 1, (3, 16))
    c0 = gen.uniform(1000, 6000, 16)
    s = c0 * (1 + 0.2 * np.tanh(z @ a) + 0.05 * np.sin(3 * z[:, :1] + np.arange(16)))
    s = s * (1 + rng.normal(0, noise, s.shape))
    u = np.linspace(0, 1, 6)
    k = (z[:, 0] * (1 - 0.5 * z[:, 1]))[:, None] * u[None, :] * 2.0 + 0.3 * z[:, 2:3] * u ** 2
    ang = np.cumsum(k, axis=1) * 0.3
    xs = np.cumsum(np.cos(ang), axis=1) * 17
    ys = np.cumsum(np.sin(ang), axis=1) * 17
    xs -= xs[:, :1]
    ys -= ys[:, :1]
    markers = np.stack([xs, ys], axis=2).reshape(n, 12)
    pose = np.column_stack([xs[:, -1], ys[:, -1], ang[:, -1]])
    contact = z[:, 1] > 0.7
    return s, markers, pose, contact


def synthetic_dataset(n: int = 200, seed: int = 0, with_pose: bool = True) -> Dataset:
    s, m, pose, contact = synthetic_actuator(n, seed)
    return Dataset(inputs=s, targets=m, input_names=INPUT_NAMES, target_names=MARKER_NAMES,
                   pose_targets=pose if with_pose else None,
                   pose_names=("tip.x", "tip.y", "tip.angle") if with_pose else (),
                   contact=contact, meta={"generator": "tests/model synthetic_actuator", "seed": seed})
