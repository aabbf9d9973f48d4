"""The inextensible layer's geometry: closed-form positions along the layer for bellow angles.

A rigid straight base, `bellows` constant-curvature arcs of fixed arc length, a rigid straight tip;
`chord = L * sinc(theta / 2)` at the mid-heading, so the layer length is exact for any angle (see
`kinematics`). Two paths with the same numbers: `evaluate` for batches of angle vectors (numpy), and
`evaluate1` / `points1` for one vector in scalar math, which is what a 100 Hz source calls (numpy's
per-call cost on arrays of a few dozen points is most of the time there).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from softtwin.profiles.profile import RobotProfile


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x) / x, exact 1 at 0 (elsewhere the quotient is good to an ulp or two, tiny x included)."""
    out = np.ones(np.shape(x))
    np.divide(np.sin(x), x, out=out, where=x != 0.0)
    return out


class Layer:
    """Closed-form layer geometry for a batch of angle vectors, at fixed arc-length queries."""

    def __init__(self, profile: RobotProfile, substeps: int) -> None:
        a = profile.actuator
        n = a.bellows
        self.n = n
        self.lengths = np.array([a.base_length_mm] + [a.bellow_pitch_mm] * n + [a.tip_length_mm])
        self.starts = np.concatenate([[0.0], np.cumsum(self.lengths)[:-1]])
        self.total = float(self.lengths.sum())
        self.lengths_list = [float(v) for v in self.lengths]
        dense = [0.0, a.base_length_mm]
        for k in range(n):
            s0 = a.base_length_mm + k * a.bellow_pitch_mm
            dense += list(s0 + a.bellow_pitch_mm * np.arange(1, substeps + 1) / substeps)
        dense.append(self.total)
        self.dense_s = np.array(dense)

    @classmethod
    def from_lengths(cls, lengths, dense_s) -> "Layer":
        """A chain of arbitrary segments (first and last rigid, the others bending), sampled at `dense_s`:
        the elastic rod's elements (`rod`), several per bellow."""
        self = cls.__new__(cls)
        self.lengths = np.asarray(lengths, dtype=np.float64)
        self.n = len(self.lengths) - 2
        self.starts = np.concatenate([[0.0], np.cumsum(self.lengths)[:-1]])
        self.total = float(self.lengths.sum())
        self.lengths_list = [float(v) for v in self.lengths]
        self.dense_s = np.asarray(dense_s, dtype=np.float64)
        return self

    def query(self, s: np.ndarray):
        """Segment index, local arc length and half the fraction of its segment of every query
        (clamped to the actuator)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.total)
        idx = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.lengths) - 1)
        local = s - self.starts[idx]
        return idx, local, 0.5 * (local / self.lengths[idx])

    def evaluate(self, angles: np.ndarray, q, headings: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Angles (B, n) -> positions (B, Q, 2) and headings (B, Q) (None unless `headings`) at the
        query `q` from `query`."""
        idx, local, half_frac = q
        b = angles.shape[0]
        seg_theta = np.zeros((b, self.n + 2))
        seg_theta[:, 1:-1] = angles
        heading0 = np.cumsum(seg_theta, axis=1) - seg_theta
        half = 0.5 * seg_theta
        chord = self.lengths * _sinc(half)
        mid = heading0 + half
        start = np.zeros((2, b, self.n + 3))       # start[:, :, j]: where segment j starts
        np.cumsum(chord * np.cos(mid), axis=1, out=start[0, :, 1:])
        np.cumsum(chord * np.sin(mid), axis=1, out=start[1, :, 1:])
        qhalf = seg_theta[:, idx] * half_frac       # half the turn up to each query
        h0 = heading0[:, idx]
        ln = local * _sinc(qhalf)
        ang = h0 + qhalf
        pos = np.empty((b, len(idx), 2))
        np.add(start[0][:, idx], ln * np.cos(ang), out=pos[..., 0])
        np.add(start[1][:, idx], ln * np.sin(ang), out=pos[..., 1])
        return pos, (h0 + (qhalf + qhalf) if headings else None)

    def _chain1(self, angles) -> tuple[list[float], list[float], list[float], list[float]]:
        """Turn, start heading and start point of every segment of one angle vector (n,)."""
        theta, head0, sx, sy = [0.0], [0.0], [0.0], [0.0]
        cum = x = y = 0.0
        for t in angles:
            theta.append(t)
            head0.append(cum)
            cum += t
        theta.append(0.0)
        head0.append(cum)
        sin, cos = math.sin, math.cos
        for length, t, h in zip(self.lengths_list, theta, head0):
            half = 0.5 * t
            chord = length * (sin(half) / half) if half else length
            x += chord * cos(h + half)
            y += chord * sin(h + half)
            sx.append(x)
            sy.append(y)
        return theta, head0, sx, sy

    def evaluate1(self, angles, q) -> tuple[list[tuple[float, float]], list[float]]:
        """One angle vector (n,) -> positions [(x, y)] and headings at the query lists `q` from
        `query_lists`: the numbers of `evaluate`, in scalar math (at 100 Hz on arrays this small,
        numpy's per-call cost is most of the time)."""
        theta, head0, sx, sy = self._chain1(angles)
        sin, cos = math.sin, math.cos
        pos, heads = [], []
        for j, local, half_frac in zip(*q):
            if local == 0.0:                  # a segment start (markers, bones, bellow ends): no trig
                pos.append((sx[j], sy[j]))
                heads.append(head0[j])
                continue
            half = theta[j] * half_frac
            ln = local * (sin(half) / half) if half else local
            h = head0[j]
            ang = h + half
            pos.append((sx[j] + ln * cos(ang), sy[j] + ln * sin(ang)))
            heads.append(h + (half + half))
        return pos, heads

    def points1(self, angles, groups) -> list[tuple[float, float]]:
        """`evaluate1`'s positions (the same numbers) at queries grouped by segment (`query_groups`)."""
        theta, head0, sx, sy = self._chain1(angles)
        sin, cos = math.sin, math.cos
        out = []
        append = out.append
        for j, items in groups:
            t, h, x0, y0 = theta[j], head0[j], sx[j], sy[j]
            for local, half_frac in items:
                if local == 0.0:
                    append((x0, y0))
                    continue
                half = t * half_frac
                ln = local * (sin(half) / half) if half else local
                ang = h + half
                append((x0 + ln * cos(ang), y0 + ln * sin(ang)))
        return out

    @staticmethod
    def query_lists(q) -> tuple[list, list, list]:
        """A `query` as Python lists, for `evaluate1`."""
        return tuple(a.tolist() for a in q)

    @staticmethod
    def query_groups(q) -> list[tuple[int, list[tuple[float, float]]]]:
        """A `query` (or its lists) as runs of one segment, in query order, for `points1`."""
        idx, local, half_frac = (list(a) for a in q)
        return [(int(j), [(lo, hf) for _, lo, hf in run])
                for j, run in itertools.groupby(zip(idx, local, half_frac), key=lambda r: r[0])]
