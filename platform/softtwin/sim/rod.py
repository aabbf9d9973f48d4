"""The inextensible layer as a continuous elastic rod: curvature varies inside a bellow.

Every bellow is cut into `elements_per_bellow` elements, each a short constant-curvature arc (the
`Layer` chain, closed form). Pressure sets a preferred turn per element: the bellow's free angle
(`kinematics`' bending curve) spread over its elements by a bend profile (the convolution's middle
bends more than its rings; a per-unit spread). Each element has a bending stiffness EI (the rings
are stiffer; pressure stiffens the bellow). External forces and an obstacle bend the rod away from
its preferred shape by the planar Kirchhoff balance at every element midpoint m_e:

    (EI_e / l_e) (phi_e - phi0_e) = M_e = sum_j [s_j > s(m_e)] (x_j - m_e) x F_j

with dead loads F_j at arc lengths s_j and, in contact, a normal force lambda n_c at the closest
point x_c (unknown lambda, closing the gap g(phi) = 0). Newton's method with the analytic Jacobian
(turning element i rotates everything beyond it about m_i), warm started from the last solution.
Without loads and obstacle the rod takes its preferred shape (no iteration: the 100 Hz free path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softtwin.profiles.profile import RobotProfile
from softtwin.sim.layer import Layer


@dataclass(frozen=True)
class RodConfig:
    elements_per_bellow: int = 4
    stiffness_n_mm2: float = 4000.0
    """EI of a bellow's middle at zero pressure (N mm^2): with it a 0.35 N tip load bends the
    straight actuator by about 15 mm at the tip (see docs/sim.md)."""
    ring_stiffness: float = 0.6
    """The bellow's ends (its rings) are (1 + this) times as stiff as its middle."""
    pressure_stiffening: float = 1.5
    """EI(p) = EI (1 + this * p / p_max): an inflated bellow resists a load better."""
    bend_profile: float = 0.5
    """Preferred curvature inside a bellow ~ 1 + this * sin(pi t), t in [0, 1] along the bellow."""
    unit_stiffness_spread: float = 0.10
    """Per-element EI spread of a unit (uniform +-)."""
    unit_profile_spread: float = 0.15
    """Per-element spread of the bend profile of a unit (uniform +-)."""
    dense_step_mm: float = 1.0
    """Spacing of the dense truth curve (and of the contact search)."""
    contact_stiffness_n_per_mm: float = 50.0
    """Penalty stiffness of the contact per probe point: 1 N pressed on one point sinks 0.02 mm."""
    max_iterations: int = 30
    final_step_rad: float = 1e-4
    """Below this balance residual the Newton step is taken without evaluating its result (the
    100 Hz source's usual case: one residual and one solve per step, warm started)."""
    converged_rad: float = 1e-6
    """A solve whose balance residual stays above this did not converge (`Rod.last_residual`)."""


@dataclass(frozen=True)
class _Query:
    """`Rod.query` of fixed arc lengths: element index, local arc length, turned fraction (lists)."""

    k: list[int]
    local: list[float]
    frac: list[float]


def _cross(d: np.ndarray, f: np.ndarray) -> np.ndarray:
    return d[..., 0] * f[..., 1] - d[..., 1] * f[..., 0]


class Rod:
    """Element geometry, stiffness and the equilibrium solver of one unit's layer."""

    def __init__(self, profile: RobotProfile, config: RodConfig, rng: np.random.Generator) -> None:
        self.config = cfg = config
        a = profile.actuator
        e = cfg.elements_per_bellow
        if e < 1:
            raise ValueError("elements_per_bellow must be >= 1")
        self.n_bellows = a.bellows
        self.n = n = a.bellows * e
        self.element_mm = a.bellow_pitch_mm / e
        self.bellow_of = np.repeat(np.arange(a.bellows), e)
        t = np.tile((np.arange(e) + 0.5) / e, a.bellows)
        w = (1.0 + cfg.bend_profile * np.sin(math.pi * t)) * (1.0 + cfg.unit_profile_spread * rng.uniform(-1, 1, n))
        sums = np.bincount(self.bellow_of, weights=w, minlength=a.bellows)
        self.weights = w / sums[self.bellow_of]
        self.ei = (cfg.stiffness_n_mm2 * (1.0 + cfg.ring_stiffness * (1.0 - np.sin(math.pi * t)))
                   * (1.0 + cfg.unit_stiffness_spread * rng.uniform(-1, 1, n)))
        self.mid_s = a.base_length_mm + self.element_mm * (np.arange(n) + 0.5)
        self.start_mm = a.base_length_mm
        self.total_mm = a.length_mm
        steps = max(int(round(self.total_mm / cfg.dense_step_mm)), 2)
        dense = np.linspace(0.0, self.total_mm, steps + 1)
        self.layer = Layer.from_lengths([a.base_length_mm] + [self.element_mm] * n + [a.tip_length_mm], dense)
        self.dense_s = dense
        self._q_dense = self.layer.query(dense)
        self._max_idx = np.maximum.outer(np.arange(n), np.arange(n))
        self._eye = np.eye(n)
        self.last_residual = 0.0
        """Max balance residual (rad) of the last `solve`."""
        nodes_s = a.base_length_mm + self.element_mm * np.arange(n + 1)
        self._tip_end = np.array([self.total_mm])
        self._tip_len = a.tip_length_mm
        self._probe_s = np.concatenate((nodes_s, self.mid_s, self._tip_end))
        self._beyond_probe = self._probe_s[None, :] > self.mid_s[:, None]
        self._force_key: bytes | None = None
        self._force_q: _Query | None = None

    # ------------------------------------------------------------------ shape
    def preferred(self, bellow_angles) -> np.ndarray:
        """Bellow angles (..., n_bellows) -> preferred element turns (..., n)."""
        return np.asarray(bellow_angles, dtype=np.float64)[..., self.bellow_of] * self.weights

    def compliance(self, pressure_fraction: float) -> np.ndarray:
        """l_e / EI_e(p) (rad per N mm) of every element."""
        return self.element_mm / (self.ei * (1.0 + self.config.pressure_stiffening * pressure_fraction))

    def bellow_angles(self, phi: np.ndarray) -> np.ndarray:
        """Element turns (n,) -> the turn of the layer across every bellow (n_bellows,)."""
        return np.bincount(self.bellow_of, weights=phi, minlength=self.n_bellows)

    def dense(self, phi: np.ndarray) -> np.ndarray:
        return self.layer.evaluate(phi[None], self._q_dense, headings=False)[0][0]

    # ------------------------------------------------------------------ equilibrium
    def query(self, s) -> "_Query":
        """The element, local arc length and turned fraction of every arc length `s` (fixed queries:
        computed once, so `pose_at` per step is only the chain and a few products)."""
        s = np.asarray(s, dtype=np.float64)
        k = np.clip(((s - self.start_mm) // self.element_mm).astype(np.intp), 0, self.n)
        local = s - self.start_mm - k * self.element_mm
        frac = np.where((k < self.n) & (local > 0.0), local / self.element_mm, 0.0)
        return _Query(k.tolist(), local.tolist(), frac.tolist())

    def _chain1(self, phi: list[float]) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
        """Element start points x, y (n + 1: the last is the tip's start), start headings (n + 1) and
        midpoints x, y (n) in scalar math: at 20 elements numpy's per-call cost is most of the time."""
        e = self.element_mm
        x0 = self.start_mm
        cos, sin = math.cos, math.sin
        xs, ys, heads, mx, my = [x0], [0.0], [0.0], [], []
        cx = cy = h = 0.0
        for p in phi:
            half = 0.5 * p
            quarter = 0.5 * half
            hc = 0.5 * e * (sin(quarter) / quarter if quarter != 0.0 else 1.0)
            ma = h + quarter
            mx.append(hc * cos(ma) + (x0 + cx))
            my.append(hc * sin(ma) + cy)
            chord = e * (sin(half) / half if half != 0.0 else 1.0)
            a = h + half
            cx += chord * cos(a)
            cy += chord * sin(a)
            h += p
            xs.append(x0 + cx)
            ys.append(cy)
            heads.append(h)
        return xs, ys, heads, mx, my

    def _ends1(self, phi: list[float]) -> tuple[list[float], list[float], list[float]]:
        """The element start points and headings of `_chain1` without the midpoints (what `pose_at` needs)."""
        e = self.element_mm
        x0 = self.start_mm
        cos, sin = math.cos, math.sin
        xs, ys, heads = [x0], [0.0], [0.0]
        cx = cy = h = 0.0
        for p in phi:
            half = 0.5 * p
            chord = e * (sin(half) / half if half != 0.0 else 1.0)
            a = h + half
            cx += chord * cos(a)
            cy += chord * sin(a)
            h += p
            xs.append(x0 + cx)
            ys.append(cy)
            heads.append(h)
        return xs, ys, heads

    def _chain(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Element start points (n + 1, 2: the last is the tip's start), start headings (n + 1,), midpoints (n, 2)."""
        xs, ys, heads, mx, my = self._chain1(phi.tolist())
        return np.array((xs, ys)).T, np.array(heads), np.array((mx, my)).T

    def _at1(self, phi: list[float], xs, ys, heads, q: "_Query") -> tuple[list[float], list[float], list[float]]:
        """Layer points x, y and headings at the queries `q` of a `_chain1` (before the first element:
        the straight base)."""
        cos, sin = math.cos, math.sin
        n = self.n
        px, py, ph = [], [], []
        for k, local, frac in zip(q.k, q.local, q.frac):
            turn = phi[k] * frac if k < n else 0.0
            half = 0.5 * turn
            ln = local * (sin(half) / half if half != 0.0 else 1.0)
            a = heads[k] + half
            px.append(xs[k] + ln * cos(a))
            py.append(ys[k] + ln * sin(a))
            ph.append(heads[k] + turn)
        return px, py, ph

    def _at(self, phi: np.ndarray, nodes: np.ndarray, head: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Layer points at arc lengths `s` from a `_chain` (before the first element: the straight base)."""
        px, py, _ = self._at1(phi.tolist(), nodes[:, 0].tolist(), nodes[:, 1].tolist(), head.tolist(), self.query(s))
        return np.array((px, py)).T

    def pose_at(self, phi: np.ndarray, s) -> tuple[np.ndarray, np.ndarray]:
        """Positions (Q, 2) and headings (Q,) at arc lengths `s` (or a `query` of them; the base's too:
        it is straight along x)."""
        q = s if isinstance(s, _Query) else self.query(s)
        phi1 = phi.tolist()
        xs, ys, heads = self._ends1(phi1)
        px, py, ph = self._at1(phi1, xs, ys, heads, q)
        return np.array((px, py)).T, np.array(ph)

    def _tip(self, nodes: np.ndarray, head: np.ndarray) -> np.ndarray:
        """(1, 2) the tip end: the rigid tip continues the last element's end heading."""
        h = head[-1]
        return (nodes[-1] + self._tip_len * np.array([math.cos(h), math.sin(h)]))[None]

    def solve(self, phi0: np.ndarray, compliance: np.ndarray, force_s: np.ndarray, force_n: np.ndarray,
              obstacle=None, warm: np.ndarray | None = None) -> tuple[np.ndarray, bool, float]:
        """Equilibrium element turns, whether the obstacle is touched, and the total contact force (N).

        Contact is a stiff penalty (`contact_stiffness_n_per_mm` per probe point: element ends,
        midpoints and the tip end), Newton on the piecewise-linear forces; its Jacobian adds
        -k C^T C over the penetrating probes (C: their moment arms about every midpoint)."""
        self.last_residual = 0.0
        if not len(force_s):
            if obstacle is None:
                return phi0, False, 0.0
            nodes, head, mids = self._chain(phi0)
            if _gaps(obstacle, np.concatenate((nodes, mids, self._tip(nodes, head))))[0].min() >= 0.0:
                return phi0, False, 0.0       # nothing pushes and the free shape is clear: it is the equilibrium
        phi = (phi0 if warm is None else warm).copy()
        r, jac, contact, force, energy = self._residual(phi, phi0, compliance, force_s, force_n, obstacle)
        norm = float(np.abs(r).max())
        for _ in range(self.config.max_iterations):
            if norm < 1e-8:           # rad: 1e-6 mm at the tip
                break
            step = np.linalg.solve(jac, -r)
            if norm < self.config.final_step_rad:
                phi = phi + step      # Newton near the solution: the residual after it is ~norm^2, not evaluated
                norm = norm * norm
                break
            big = float(np.abs(step).max())
            t = min(1.0, 0.05 / big) if big > 0 else 1.0      # trust region: 0.05 rad per element
            for _ in range(12):     # backtracking on the energy: the contact forces are only piecewise smooth
                trial = phi + t * step
                r2, jac2, contact2, force2, energy2 = self._residual(trial, phi0, compliance, force_s, force_n,
                                                                     obstacle)
                norm2 = float(np.abs(r2).max())
                if energy2 < energy or norm2 < 0.5 * norm:
                    break
                t *= 0.5
            else:
                break
            phi, r, jac, contact, force, norm, energy = trial, r2, jac2, contact2, force2, norm2, energy2
        self.last_residual = norm
        return phi, contact, force

    def _force_query(self, force_s: np.ndarray) -> _Query:
        """`query` of the load points, kept while they stay (a load holds for seconds)."""
        key = force_s.tobytes()
        if self._force_key != key:
            self._force_key, self._force_q = key, self.query(force_s)
        return self._force_q

    def _residual(self, phi, phi0, compliance, force_s, force_n, obstacle):
        """Balance residual phi - phi0 - c M(phi), its Jacobian, contact flag, total contact force and
        the potential energy (elastic + dead loads + penalty, N mm) that the line search lowers."""
        n = self.n
        k_c = self.config.contact_stiffness_n_per_mm
        phi1 = phi.tolist()
        xs, ys, heads, mx, my = self._chain1(phi1)
        mids = np.array((mx, my)).T
        mom = np.zeros(n)
        dk = np.zeros(n)
        dev = phi - phi0
        energy = 0.5 * float((dev * dev / compliance).sum())
        if len(force_s):
            beyond_f = force_s[None, :] > self.mid_s[:, None]
            px, py, _ = self._at1(phi1, xs, ys, heads, self._force_query(force_s))
            xf = np.array((px, py)).T
            energy -= float((xf * force_n).sum())
            d = xf[None, :, :] - mids[:, None, :]
            mom += (beyond_f * _cross(d, force_n[None])).sum(axis=1)
            dk -= (beyond_f * (d * force_n[None]).sum(axis=2)).sum(axis=1)
        extra = None
        contact, force = False, 0.0
        if obstacle is not None:
            h = heads[-1]
            pts = np.array((xs + mx + [xs[-1] + self._tip_len * math.cos(h)],
                            ys + my + [ys[-1] + self._tip_len * math.sin(h)])).T
            gap, nrm = _gaps(obstacle, pts)
            act = np.flatnonzero(gap < 0.0)
            if act.size:
                contact = True
                f = (-k_c * gap[act])[:, None] * nrm[act]
                energy += 0.5 * k_c * float((gap[act] ** 2).sum())
                force = float(np.hypot(*f.sum(axis=0)))
                d = pts[act][None, :, :] - mids[:, None, :]
                b = self._beyond_probe[:, act]
                mom += (b * _cross(d, f[None])).sum(axis=1)
                dk -= (b * (d * f[None]).sum(axis=2)).sum(axis=1)
                c = b * _cross(d, nrm[act][None])          # (n, active)
                extra = k_c * (c @ c.T)
        a = dk[self._max_idx]
        if extra is not None:
            a -= extra
        return dev - compliance * mom, self._eye - compliance[:, None] * a, contact, force, energy


def _gaps(obstacle, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed gap of every point to an obstacle and the outward normal there."""
    c = np.asarray(obstacle.point, dtype=np.float64)
    if obstacle.kind == "wall":
        nrm = np.asarray(obstacle.normal, dtype=np.float64)
        return (pts - c) @ nrm, np.broadcast_to(nrm, pts.shape)
    v = pts - c
    r = np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-12)
    return r - obstacle.radius_mm, v / r[:, None]
