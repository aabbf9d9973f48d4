"""Planar kinematics of a bellows actuator with an inextensible layer, and obstacle contact.

Two models (`BendConfig.model`). "rod" (the default): the layer is a continuous elastic rod
(`rod`): several elements per bellow, external loads (`loads`), a penalty contact with a force,
markers at the unit's glued arc lengths (`marker_s_mm`), a dense truth every 1 mm. "arcs": the first
simulator, described below; the free bending curve is shared by both (the rod's preferred shape).

Geometry (base frame of `softtwin.profiles.profile`: x along the actuator at rest, y toward the
bending side, mm and rad). The inextensible layer is the reference curve: a rigid straight base
of `base_length_mm`, then `bellows` constant-curvature arcs of fixed arc length `bellow_pitch_mm`
(bellow k turns by its angle theta_k), then a rigid straight tip. Positions are integrated in closed
form along the layer (`chord = L * sinc(theta / 2)` at the mid-heading), so the layer length is
exact for any angle. Markers, bones and sensors are points of the layer at their rest arc lengths.

Free bending: theta_k(p) = theta_max_k * tanh(kappa_k * u ** gamma_k) / tanh(kappa_k), u = p / p_max,
a smooth, monotone curve with a slow onset and a soft saturation, slightly different per bellow
(the spread is drawn once from `BendConfig.unit_seed`, so it is a property of the unit, not of a run).

Contact (the case constant-curvature models get wrong): an obstacle (a round rod seen as a point
with a radius, or a wall) in the bending plane must not be penetrated by the layer. As pressure rises
past the first-contact pressure p1 (the free chain just touches), the bellows proximal to the
contact keep following the pressure, while the bellow at the contact and the ones beyond it stop
at their contact angles and are straightened by one common factor alpha in [0, 1] just enough to
stay out of the obstacle. When even a straight distal chain would penetrate, the contact moves one
bellow toward the base (a new stage starting from the configuration reached) and so on. Every stage
starts from the previous stage's end configuration, so the angles are continuous in the pressure.
The first-contact and stage-change pressures depend on the obstacle only; they are found once per
obstacle (vectorised grid search, refined three times) and cached. The state is a function of
(effective pressure, obstacle) only.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from softtwin.profiles.profile import RobotProfile
from softtwin.sim.layer import Layer
from softtwin.sim.loads import Load
from softtwin.sim.rod import Rod, RodConfig


@dataclass(frozen=True)
class BendConfig:
    gamma: float = 1.5
    """Onset exponent of the pressure -> bend curve."""
    kappa: float = 1.3
    """Saturation of the pressure -> bend curve (tanh argument at full pressure)."""
    gain_spread: float = 0.06
    gamma_spread: float = 0.08
    kappa_spread: float = 0.15
    unit_seed: int = 2018
    """Seeds the per-bellow spread: the same unit (same physics) for every run seed."""
    substeps: int = 8
    """Layer samples per bellow for contact checks and the dense curve (model "arcs")."""
    model: str = "rod"
    """"rod": the layer is a continuous elastic rod (`rod`) with loads and contact forces;
    "arcs": one constant-curvature arc per bellow, contact by straightening (the first simulator)."""
    rod: RodConfig = field(default_factory=RodConfig)
    marker_offset_sd_mm: float = 0.7
    """Markers are glued near, not at, the bellow boundaries: the unit's true arc length of every
    moving marker is the profile's plus a normal offset of this SD (model "rod"; 0 puts them exactly)."""
    marker_measure_sd_mm: float = 0.2
    """SD of the arc lengths a lab measures on the unit at calibration (`measured_marker_s_mm`)."""

    def __post_init__(self) -> None:
        if self.model not in ("rod", "arcs"):
            raise ValueError("BendConfig.model must be 'rod' or 'arcs'")


@dataclass(frozen=True)
class Obstacle:
    """`kind` "point": a rod of `radius_mm` centred at `point`; "wall": the half-plane behind the
    line through `point` with outward unit `normal` (free space is where (q - point) . normal >= 0)."""

    kind: str
    point: tuple[float, float]
    normal: tuple[float, float] = (0.0, 0.0)
    radius_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("point", "wall"):
            raise ValueError("obstacle kind must be 'point' or 'wall'")
        if self.kind == "wall":
            n = math.hypot(*self.normal)
            if not n > 0:
                raise ValueError("a wall needs a non-zero normal")
            object.__setattr__(self, "normal", (self.normal[0] / n, self.normal[1] / n))
        if self.radius_mm < 0:
            raise ValueError("radius_mm must be >= 0")
        object.__setattr__(self, "point", (float(self.point[0]), float(self.point[1])))
        object.__setattr__(self, "_c", np.array(self.point))      # not fields: equality stays on the above
        object.__setattr__(self, "_n", np.array(self.normal, dtype=np.float64))

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed clearance of a batch of polylines (B, P, 2): (B,), negative when penetrating.
        For a rod the distance to the polyline segments is used, so it cannot slip between samples."""
        if self.kind == "wall":
            return ((points - self._c) @ self._n).min(axis=1)
        a = points[:, :-1]
        d = points[:, 1:] - a
        w = self._c - a
        t = np.einsum("bpi,bpi->bp", w, d) / np.maximum(np.einsum("bpi,bpi->bp", d, d), 1e-12)
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        w -= t[..., None] * d
        return np.sqrt(np.einsum("bpi,bpi->bp", w, w).min(axis=1)) - self.radius_mm

    def clearance1(self, points) -> float:
        """`clearance` of one polyline, (P, 2) or P (x, y) pairs, in scalar math: the per-sample path,
        where numpy's per-call cost on ~40 points is most of the time."""
        if isinstance(points, np.ndarray):
            points = points.tolist()
        cx, cy = self.point
        if self.kind == "wall":
            nx, ny = self.normal
            return min((x - cx) * nx + (y - cy) * ny for x, y in points)
        best = math.inf
        ax, ay = points[0]
        for bx, by in points[1:]:
            dx, dy, wx, wy = bx - ax, by - ay, cx - ax, cy - ay
            t = (wx * dx + wy * dy) / max(dx * dx + dy * dy, 1e-12)
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            ex, ey = wx - t * dx, wy - t * dy
            d2 = ex * ex + ey * ey
            if d2 < best:
                best = d2
            ax, ay = bx, by
        return math.sqrt(best) - self.radius_mm


@dataclass(frozen=True)
class ObstacleConfig:
    point_fraction: float = 0.5
    rod_radius_mm: tuple[float, float] = (2.0, 6.0)
    wall_tilt_rad: float = 0.4
    min_contact_s_fraction: float = 0.5
    """Contacts start this fraction of a pitch into bellow 1 (the base part cannot be touched)."""
    min_rest_clearance_mm: float = 1.0
    hit_fraction: tuple[float, float] = (0.15, 0.95)
    """Random obstacles are hit at this fraction of the pressure range (effective pressure)."""


@dataclass(frozen=True)
class Shape:
    """The actuator's configuration and everything derived from it (base frame, mm, rad)."""

    angles_rad: np.ndarray
    """(n_bellows,) bending angle of every bellow (turn of the layer's tangent across it)."""
    markers_mm: np.ndarray
    """(n_markers, 2) marker positions; marker 0 (on the rigid base) never moves."""
    bone_poses: np.ndarray
    """(n_bones, 3) x_mm, y_mm, heading_rad of the layer at every bone's rest arc length."""
    _layer: np.ndarray | Callable[[], np.ndarray] = field(repr=False, compare=False)
    """`layer_mm`, or the function that computes it on first use."""
    layer_s_mm: np.ndarray
    """(P,) arc length of every layer sample."""
    contact: bool
    effective_kpa: float = 0.0
    obstacle: Obstacle | None = field(default=None, repr=False, compare=False)
    element_angles_rad: np.ndarray | None = field(default=None, repr=False, compare=False)
    """(n_elements,) turn of every rod element (model "rod"; None for "arcs")."""
    loads: tuple[Load, ...] = field(default=(), repr=False, compare=False)
    contact_force_n: float = 0.0
    """Total normal force on the obstacle (model "rod")."""
    converged: bool = True
    """False when the rod's equilibrium was not found (a jam the solver could not resolve)."""

    @property
    def sensed_angles_rad(self) -> np.ndarray:
        """What the colour sensors' model reads: the element turns of a rod, else the bellow angles."""
        return self.angles_rad if self.element_angles_rad is None else self.element_angles_rad

    @property
    def layer_mm(self) -> np.ndarray:
        """(P, 2) dense layer curve from the base (s=0) to the tip end. Computed when first asked
        for: without an obstacle the 100 Hz source needs only markers and bones (a third of the points)."""
        layer = self._layer
        if callable(layer):
            layer = layer()
            object.__setattr__(self, "_layer", layer)
        return layer

    @property
    def clearance_mm(self) -> float:
        """Clearance to the obstacle (>= 0 when there is one; inf without), computed when first asked for."""
        if self.obstacle is None:
            return math.inf
        clearance = self.__dict__.get("_clearance")
        if clearance is None:
            clearance = self.obstacle.clearance1(self.layer_mm)
            object.__setattr__(self, "_clearance", clearance)
        return clearance


@functools.lru_cache(maxsize=8)
def _unit_grid(n: int) -> np.ndarray:
    xs = np.linspace(0.0, 1.0, n)
    xs.flags.writeable = False
    return xs


def _last_nonnegative(f, grid: int = 9, tol_mm: float = 1e-4, max_iter: int = 40, f1=None) -> float:
    """Largest x in [0, 1] before the first sign change of a (vectorised) clearance f(x) >= 0 at 0:
    a coarse batch grid finds the first crossing, Illinois regula falsi refines it. The result
    is always on the feasible side (f >= 0), within `tol_mm` of touching. 0 if f(0) < 0.
    `f1(x) -> float`, when given, is f at one x (cheaper than a batch of one)."""
    xs = _unit_grid(grid)
    fs = f(xs)
    if fs[0] < 0:
        return 0.0
    bad = np.flatnonzero(fs < 0)
    if bad.size == 0:
        return 1.0
    i = int(bad[0])
    a, b, fa, fb = float(xs[i - 1]), float(xs[i]), float(fs[i - 1]), float(fs[i])
    side = 0
    for _ in range(max_iter):
        if fa <= tol_mm or b - a < 1e-12:
            break
        x = (a * fb - b * fa) / (fb - fa)
        fx = f1(x) if f1 is not None else float(f(np.array([x]))[0])
        if fx >= 0:
            a, fa = x, fx
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = x, fx
            if side == -1:
                fa *= 0.5
            side = -1
    return a


@dataclass
class _Stage:
    p_start: float
    k: int              # first clamped bellow (0-based)
    ref: np.ndarray     # angles of bellows k.. at the stage start (scaled by alpha)
    p_end: float = math.inf
    alpha: float | None = None   # k == 0: every bellow is clamped, so alpha does not depend on the pressure


class Kinematics:
    """Free bending curve, layer geometry and the contact solver of one unit."""

    def __init__(self, profile: RobotProfile, config: BendConfig | None = None) -> None:
        self.profile = profile
        self.config = cfg = config or BendConfig()
        a = profile.actuator
        self.n = a.bellows
        self.max_pressure_kpa = a.max_pressure_kpa
        rng = np.random.default_rng(cfg.unit_seed)
        spread = rng.uniform(-1.0, 1.0, size=(3, self.n))
        self.theta_max = a.max_bend_rad_per_bellow * (1.0 + cfg.gain_spread * spread[0])
        self.gamma = cfg.gamma * (1.0 + cfg.gamma_spread * spread[1])
        self.kappa = cfg.kappa * (1.0 + cfg.kappa_spread * spread[2])
        self._tanh_k = np.tanh(self.kappa)
        self.layer = Layer(profile, cfg.substeps)
        self._q_dense = self.layer.query(self.layer.dense_s)
        self._q_markers = self.layer.query(np.array(profile.markers.rest_s_mm))
        self._q_bones = self.layer.query(np.array([b.rest_s_mm for b in profile.bones]))
        self._n_dense, self._n_markers = len(self._q_dense[0]), len(self._q_markers[0])
        self._cache: tuple[Obstacle, list[_Stage]] | None = None
        # which bellow holds each dense sample (contact on the base counts as bellow 0, on the tip as the last)
        seg = self._q_dense[0]
        self._dense_bellow = np.clip(seg - 1, 0, self.n - 1)
        self._bend = list(zip(self.theta_max.tolist(), self.kappa.tolist(), self.gamma.tolist(),
                              self._tanh_k.tolist()))
        self._n_bones = len(self._q_bones[0])
        self._g_dense = self.layer.query_groups(self._q_dense)
        self._ql_ends = self.layer.query_lists(tuple(np.concatenate(ab) for ab in zip(self._q_markers, self._q_bones)))
        self._splits: dict[int, tuple] = {}
        self._dense_s = self.layer.dense_s.copy()
        self._dense_s.flags.writeable = False     # shared by every Shape
        self.rod: Rod | None = None
        self.marker_s_mm = np.array(profile.markers.rest_s_mm, dtype=np.float64)
        self.measured_marker_s_mm = self.marker_s_mm.copy()
        if cfg.model == "rod":
            self._init_rod(profile, cfg)

    def _init_rod(self, profile: RobotProfile, cfg: BendConfig) -> None:
        """The rod of this unit, and its markers where they were glued (a property of the unit)."""
        rng = np.random.default_rng([cfg.unit_seed, 0x60D])
        self.rod = rod = Rod(profile, cfg.rod, rng)
        nominal = np.array(profile.markers.rest_s_mm, dtype=np.float64)
        offset = rng.normal(0.0, cfg.marker_offset_sd_mm, len(nominal)) if cfg.marker_offset_sd_mm > 0 else 0 * nominal
        offset[list(profile.markers.fixed)] = 0.0
        true_s = np.clip(nominal + offset, 0.0, rod.total_mm)
        self.marker_s_mm = true_s
        self.measured_marker_s_mm = true_s + (rng.normal(0.0, cfg.marker_measure_sd_mm, len(true_s))
                                              if cfg.marker_measure_sd_mm > 0 else 0.0)
        self._rod_ends_s = np.concatenate([true_s, [b.rest_s_mm for b in profile.bones]])
        self._rod_ends_q = rod.query(self._rod_ends_s)
        self._dense_s = rod.dense_s.copy()
        self._dense_s.flags.writeable = False
        self._warm: np.ndarray | None = None
        self._warm_key: Obstacle | None = None
        self._first_contact: tuple[Obstacle, float] | None = None
        self._dense_bellow = np.clip(np.searchsorted(self.layer.starts, rod.dense_s, side="right") - 2, 0, self.n - 1)

    def _rod_first_contact(self, obstacle: Obstacle) -> float:
        """Effective pressure at which the free rod first touches `obstacle` (grid, then bisection; cached):
        a small rod can be swept past, so the first crossing is searched, not any."""
        if self._first_contact is not None and self._first_contact[0] == obstacle:
            return self._first_contact[1]
        rod = self.rod
        clear = lambda p: obstacle.clearance1(rod.dense(rod.preferred(self._free1(p))))  # noqa: E731
        grid = np.linspace(0.0, float(self.max_pressure_kpa), 33)
        bad = [i for i, p in enumerate(grid.tolist()) if clear(p) < 0.0]
        if not bad:
            p1 = float(grid[-1])
        elif bad[0] == 0:
            p1 = 0.0
        else:
            lo, hi = float(grid[bad[0] - 1]), float(grid[bad[0]])
            for _ in range(16):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if clear(mid) >= 0.0 else (lo, mid)
            p1 = lo
        self._first_contact = (obstacle, p1)
        return p1

    def _solve_rod(self, effective_kpa: float, obstacle: Obstacle | None, loads: tuple[Load, ...]) -> Shape:
        rod = self.rod
        p = float(min(max(effective_kpa, 0.0), self.max_pressure_kpa))
        phi0 = rod.preferred(self._free1(p))
        s = np.array([v for ld in loads for v in ld.s_mm], dtype=np.float64)
        f = np.array([v for ld in loads for v in ld.force_n], dtype=np.float64).reshape(-1, 2)
        loaded = obstacle is not None or len(s) > 0
        comp = rod.compliance(p / self.max_pressure_kpa)
        warm = self._warm if loaded and self._warm_key == obstacle else None
        phi, contact, lam = rod.solve(phi0, comp, s, f, obstacle, warm=warm) if (warm is not None or not loaded) \
            else (None, False, 0.0)
        for fine in (1, 4):               # no solution nearby, or Newton lost it: walk there in small steps
            if phi is not None and rod.last_residual <= rod.config.converged_rad:
                break
            phi, contact, lam = self._walk(p, obstacle, s, f, fine)
        converged = rod.last_residual <= rod.config.converged_rad
        self._warm, self._warm_key = (phi, obstacle) if loaded and converged else (None, None)
        pos, head = rod.pose_at(phi, self._rod_ends_q)
        nm = len(self.marker_s_mm)
        bones = np.concatenate([pos[nm:], head[nm:, None]], axis=1)
        return Shape(angles_rad=rod.bellow_angles(phi), markers_mm=pos[:nm].copy(), bone_poses=bones,
                     _layer=functools.partial(rod.dense, phi), layer_s_mm=self._dense_s, contact=contact,
                     effective_kpa=p, obstacle=obstacle, element_angles_rad=phi, loads=tuple(loads),
                     contact_force_n=lam, converged=converged)

    def _walk(self, p: float, obstacle: Obstacle | None, s: np.ndarray, f: np.ndarray, fine: int):
        """Continuation from a shape clear of the obstacle (free, below its first contact) to the target,
        in steps of pressure (4 kPa / fine) and load (0.1 N / fine); Newton converges from each."""
        rod = self.rod
        pmax = self.max_pressure_kpa
        p_start = min(p, self._rod_first_contact(obstacle)) if obstacle is not None else p
        n_p = math.ceil((p - p_start) * fine / 4.0)
        n_f = math.ceil(float(np.abs(f).sum()) * fine / 0.1) if len(s) else 0
        steps = int(min(12 * fine, max(n_p, n_f, 1)))
        warm = rod.preferred(self._free1(p_start))
        for tau in np.arange(1, steps + 1) / steps:
            pt = p_start + tau * (p - p_start)
            warm, contact, lam = rod.solve(rod.preferred(self._free1(pt)), rod.compliance(pt / pmax), s, f * tau,
                                           obstacle, warm=warm)
        return warm, contact, lam

    def _free1(self, p: float) -> list[float]:
        """`free_angles` of one pressure in scalar math (the same numbers, without numpy calls)."""
        u = min(max(p / self.max_pressure_kpa, 0.0), 1.0)
        return [tm * math.tanh(k * u ** g) / tk for tm, k, g, tk in self._bend]

    # ---------------------------------------------------------------- free bending
    def free_angles(self, effective_kpa) -> np.ndarray:
        """Free bending angles for a scalar (n,) or an array (B, n) of effective pressures."""
        if isinstance(effective_kpa, (float, int)):
            return np.array(self._free1(float(effective_kpa)))
        p = np.asarray(effective_kpa, dtype=np.float64)
        u = np.clip(p / self.max_pressure_kpa, 0.0, 1.0)[..., None]
        return self.theta_max * np.tanh(self.kappa * u ** self.gamma) / self._tanh_k

    # ---------------------------------------------------------------- geometry
    def dense(self, angles: np.ndarray) -> np.ndarray:
        """(B, n) bellow angles -> (B, P, 2) layer samples (a rod's bellows bent with their free profile)."""
        if self.rod is not None:
            return self.rod.layer.evaluate(self._rod_phi(angles), self.rod._q_dense, headings=False)[0]
        return self.layer.evaluate(np.atleast_2d(angles), self._q_dense, headings=False)[0]

    def _rod_phi(self, angles: np.ndarray) -> np.ndarray:
        a = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        return a[:, self.rod.bellow_of] * self.rod.weights

    def shape(self, angles: np.ndarray, contact: bool = False, effective_kpa: float = 0.0,
              obstacle: Obstacle | None = None) -> Shape:
        angles = np.array(angles, dtype=np.float64).reshape(self.n)
        return self._shape1(angles, angles.tolist(), contact, effective_kpa, obstacle)

    def _shape1(self, angles: np.ndarray, angle_list: list[float], contact: bool, effective_kpa: float,
                obstacle: Obstacle | None) -> Shape:
        nm = self._n_markers
        pos, heads = self.layer.evaluate1(angle_list, self._ql_ends)
        bones = np.array([(x, y, h) for (x, y), h in zip(pos[nm:], heads[nm:])])
        return Shape(angles_rad=angles, markers_mm=np.array(pos[:nm]), bone_poses=bones,
                     _layer=functools.partial(self._dense1, angle_list), layer_s_mm=self._dense_s, contact=contact,
                     effective_kpa=float(effective_kpa), obstacle=obstacle)

    def _dense1(self, angle_list: list[float]) -> np.ndarray:
        return np.array(self.layer.points1(angle_list, self._g_dense))

    def positions_at(self, angles: np.ndarray, s_mm) -> tuple[np.ndarray, np.ndarray]:
        """Layer points and headings at arbitrary arc lengths: (B, Q, 2), (B, Q). A rod's bellows are
        bent with their free profile (exact for free bending, an approximation under loads)."""
        if self.rod is not None:
            return self.rod.layer.evaluate(self._rod_phi(angles), self.rod.layer.query(np.atleast_1d(s_mm)))
        return self.layer.evaluate(np.atleast_2d(angles), self.layer.query(np.atleast_1d(s_mm)))

    # ---------------------------------------------------------------- contact
    def _feasible(self, angles: np.ndarray, obstacle: Obstacle) -> np.ndarray:
        return obstacle.clearance(self.dense(angles)) >= 0.0

    @staticmethod
    def _first_false(values: np.ndarray, make, feasible, levels: int = 3, grid: int = 33) -> float:
        """Smallest x in [values[0], values[-1]] where feasible(make(x)) turns False (inf if never)."""
        lo, hi = float(values[0]), float(values[-1])
        xs = np.linspace(lo, hi, grid)
        ok = feasible(make(xs))
        if ok.all():
            return math.inf
        for _ in range(levels):
            i = int(np.argmin(ok))
            if i == 0:
                return float(xs[0])
            xs = np.linspace(xs[i - 1], xs[i], grid)
            ok = feasible(make(xs))
            ok[0] = True
        i = int(np.argmin(ok)) if not ok.all() else grid - 1
        return float(xs[max(i - 1, 0)])

    def _stage_config(self, st: _Stage, p: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        ang = self.free_angles(np.broadcast_to(p, np.shape(alpha)))
        ang = np.atleast_2d(ang).copy()
        ang[:, st.k:] = np.asarray(alpha).reshape(-1, 1) * st.ref
        return ang

    def _stages(self, obstacle: Obstacle) -> list[_Stage]:
        if self._cache is not None and (self._cache[0] is obstacle or self._cache[0] == obstacle):
            return self._cache[1]
        feas = lambda a: self._feasible(a, obstacle)  # noqa: E731
        pmax = self.max_pressure_kpa
        stages: list[_Stage] = []
        p1 = self._first_false(np.array([0.0, pmax]), self.free_angles, feas)
        if math.isfinite(p1):
            # the bellow at the first contact point
            clear = self._point_clearance(self.dense(self.free_angles(np.array([p1])))[0], obstacle)
            k = int(self._dense_bellow[int(np.argmin(clear))])
            ref = self.free_angles(p1)[k:].copy()
            st = _Stage(p1, k, ref)
            stages.append(st)
            while True:
                zero = lambda ps, st=st: self._stage_config(st, ps, np.zeros(len(ps)))  # noqa: E731
                p_end = self._first_false(np.array([st.p_start, pmax]), zero, feas)
                st.p_end = p_end
                if not math.isfinite(p_end) or st.k == 0:
                    break
                end = self._stage_config(st, np.array([p_end]), np.zeros(1))[0]
                st = _Stage(p_end, st.k - 1, end[st.k - 1:].copy())
                stages.append(st)
        self._cache = (obstacle, stages)
        return stages

    @staticmethod
    def _point_clearance(points: np.ndarray, obstacle: Obstacle) -> np.ndarray:
        c = np.asarray(obstacle.point)
        if obstacle.kind == "wall":
            return (points - c) @ np.asarray(obstacle.normal)
        return np.hypot(*(points - c).T) - obstacle.radius_mm

    def first_contact_kpa(self, obstacle: Obstacle) -> float:
        """Effective pressure at which the free actuator first touches `obstacle` (inf if never)."""
        st = self._stages(obstacle)
        return st[0].p_start if st else math.inf

    def solve_angles(self, effective_kpa: float, obstacle: Obstacle | None) -> tuple[np.ndarray, bool]:
        """Bellow angles at `effective_kpa` with `obstacle` (or none), and whether it is in contact."""
        if self.rod is not None:
            shape = self.solve(effective_kpa, obstacle)
            return shape.angles_rad, shape.contact
        angles, contact = self._solve1(effective_kpa, obstacle)
        return np.array(angles), contact

    def _solve1(self, effective_kpa: float, obstacle: Obstacle | None) -> tuple[list[float], bool]:
        p = float(min(max(effective_kpa, 0.0), self.max_pressure_kpa))
        free = self._free1(p)
        if obstacle is None:
            return free, False
        stages = self._stages(obstacle)
        if not stages or p < stages[0].p_start:
            return free, False
        st = next((s for s in stages if s.p_start <= p < s.p_end), stages[-1])
        k, ref, head = st.k, st.ref.tolist(), free[:st.k]
        if k == 0 and st.alpha is not None:
            return [st.alpha * r for r in ref], True

        def clear(alphas: np.ndarray) -> np.ndarray:     # the stage's configurations for a batch of alphas
            ang = np.empty((len(alphas), self.n))
            ang[:, :k] = head
            ang[:, k:] = alphas[:, None] * st.ref
            return obstacle.clearance(self.layer.evaluate(ang, self._q_dense, headings=False)[0])

        # the base and the free bellows before k do not move with alpha: their part of the clearance
        # once (the same numbers as over the whole layer: a min of the two parts)
        q_fixed, q_moving = self._split_dense(k)
        fixed = obstacle.clearance1(self.layer.points1(free, q_fixed))

        def clear1(alpha: float) -> float:
            moving = self.layer.points1(head + [alpha * r for r in ref], q_moving)
            return min(fixed, obstacle.clearance1(moving))

        alpha = _last_nonnegative(clear, grid=9, f1=clear1)
        if k == 0:
            st.alpha = alpha
        return head + [alpha * r for r in ref], True

    def _split_dense(self, k: int) -> tuple[list, list]:
        """The dense queries (`query_groups`) on the base and bellows < k, and those from the last of them on."""
        split = self._splits.get(k)
        if split is None:
            i = int(np.searchsorted(self._q_dense[0], k + 1))    # the first on bellow k (segment k + 1)
            ql = self.layer.query_lists(self._q_dense)
            split = self._splits[k] = (self.layer.query_groups(q[:i] for q in ql),
                                       self.layer.query_groups(q[i - 1:] for q in ql))
        return split

    def solve(self, effective_kpa: float, obstacle: Obstacle | None = None, loads: tuple[Load, ...] = ()) -> Shape:
        """The shape at `effective_kpa` with an obstacle and external loads (loads need model "rod")."""
        if self.rod is not None:
            return self._solve_rod(effective_kpa, obstacle, tuple(loads))
        if loads:
            raise ValueError('external loads need BendConfig(model="rod")')
        angles, contact = self._solve1(effective_kpa, obstacle)
        return self._shape1(np.array(angles), angles, contact, effective_kpa, obstacle)

    # ---------------------------------------------------------------- obstacles
    def _valid(self, obstacle: Obstacle, checks: int = 6) -> bool:
        """The solver keeps the actuator out of `obstacle` over the whole pressure range."""
        ps = np.linspace(0.0, self.max_pressure_kpa, checks)
        if self.rod is not None:
            warm = self._warm
            ok = all(self.solve(p, obstacle).clearance_mm >= -0.2 for p in ps)
            self._warm = warm
            return ok
        shapes = np.array([self.solve_angles(p, obstacle)[0] for p in ps])
        return bool(np.all(obstacle.clearance(self.dense(shapes)) >= -1e-6))

    def sample_obstacle(self, rng: np.random.Generator, hit_kpa: float, config: ObstacleConfig | None = None
                        ) -> Obstacle | None:
        """A random obstacle that the free actuator touches at about `hit_kpa` effective pressure:
        a rod or a wall placed where a random point of the layer (bellow 1 to the tip) is at `hit_kpa`,
        on the side it moves toward. None if no valid obstacle was found (the straight actuator must
        stay clear)."""
        cfg = config or ObstacleConfig()
        a = self.profile.actuator
        for _ in range(20):
            s = rng.uniform(a.base_length_mm + cfg.min_contact_s_fraction * a.bellow_pitch_mm, self.layer.total)
            pa = self.free_angles(np.array([hit_kpa, hit_kpa + 0.01 * self.max_pressure_kpa]))
            pos, head = self.positions_at(pa, np.array([s]))
            q = pos[0, 0]
            v = pos[1, 0] - q
            nv = math.hypot(*v)
            if nv < 1e-9:
                continue
            v = v / nv
            if rng.random() < cfg.point_fraction:
                r = rng.uniform(*cfg.rod_radius_mm)
                ob = Obstacle("point", tuple(q + v * r), radius_mm=r)
            else:
                tilt = rng.uniform(-cfg.wall_tilt_rad, cfg.wall_tilt_rad)
                c, sn = math.cos(tilt), math.sin(tilt)
                n = (-(c * v[0] - sn * v[1]), -(sn * v[0] + c * v[1]))
                ob = Obstacle("wall", tuple(q), normal=n)
            if ob.clearance(self.dense(np.zeros((1, self.n))))[0] >= cfg.min_rest_clearance_mm and self._valid(ob):
                return ob
        return None
