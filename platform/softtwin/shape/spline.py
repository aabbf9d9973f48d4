"""A piecewise cubic spline through the markers, parameterised by arc length.

The markers are ordered from the base to the tip, in the robot base frame (mm), 2D ``(x, y)`` or
3D ``(x, y, z)``. The fit is:

1. chord-length knots: ``t_0 = 0``, ``t_i = t_{i-1} + |p_i - p_{i-1}|``;
2. an interpolating cubic spline per coordinate over those knots;
3. ``refinements`` times (default 1): the arc length of each segment of that spline is integrated
   (Simpson's rule on the exact speed at both knots and the midpoint) and the spline is rebuilt
   on the cumulative arc lengths.

After one refinement the knot ``t_i`` is the arc length of the final curve at marker ``i`` to
within 3e-3 mm at 0.45 rad of bending per 17 mm segment (7e-5 mm at 0.17 rad), against 0.65 mm
for the chord-length knots; a second refinement changes the knots by less than 1e-3 mm. Between
knots the parameter is arc length to within 0.6 % (the speed ``|p'(u)|``; see the tests).

End conditions. The default is **not-a-knot** (third derivative continuous across the second
and the last-but-one marker; the default of MATLAB's ``spline`` and of scipy's ``CubicSpline``).
With six markers on a pressurised bellows the curve is close to an arc of constant curvature right
to the ends (the same pressure drives every chamber), and not-a-knot reproduces such an arc with
an end-tangent error of about 0.18 (h/R)^3 rad (h the marker spacing: 0.013 rad at 0.45 rad per
segment, 9e-4 rad at 0.17), whereas the natural condition (zero second derivative at both ends)
forces the curvature to zero at the first and last marker, which the actuator does not have, and
errs ten times more (0.12 and 0.05 rad). ``"natural"`` stays available
(``end_condition="natural"``) for robots whose ends really are moment-free. With 3 markers
not-a-knot is the single parabola through them, with 2 the straight line.

The construction is closed form in numpy: the system of the second derivatives is assembled from
constant matrices (it is linear in the knot intervals) and solved by LAPACK's ``dgesv`` called
directly; every other step is one small matrix product. scipy's ``CubicSpline`` costs ~120 us per
construction on this kind of machine; this fit with one refinement costs ~21 us.
``ArcLengthSpline.evaluate`` gives positions and unit tangents at any arc lengths; beyond the ends
it extrapolates along the end tangent (a straight, rigid continuation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from softtwin.errors import SofttwinError

END_CONDITIONS = ("not-a-knot", "natural")


class SplineError(SofttwinError, ValueError):
    """Markers that no spline can go through (too few, not finite, coincident)."""


@dataclass(eq=False, slots=True)
class ArcLengthSpline:
    """A fitted spline.

    ``knots`` (K,): the arc length at each marker, ``knots[0] == 0``, ``knots[-1]`` the length.
    ``coeffs`` (K-1, 4, dims): segment ``i`` is ``a + b*xi + c*xi**2 + d*xi**3`` (rows a, b, c, d)
    in the normalised parameter ``xi = (u - knots[i]) / (knots[i+1] - knots[i])`` in [0, 1].
    """

    knots: np.ndarray
    coeffs: np.ndarray

    @property
    def dims(self) -> int:
        return int(self.coeffs.shape[2])

    @property
    def length_mm(self) -> float:
        return float(self.knots[-1])

    @property
    def knot_tangents(self) -> np.ndarray:
        """Unit tangents (K, dims) at the markers."""
        d = np.concatenate((self.coeffs[:, 1], (self.coeffs[-1, 1:] * _DERIV_END[:, None]).sum(axis=0)[None]))
        return d / np.sqrt((d * d).sum(axis=1, keepdims=True))

    def evaluate(self, s_mm) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, dims) and unit tangents (n, dims) at arc lengths ``s_mm`` (n,).

        Outside [0, length] the curve continues straight along its end tangent."""
        pos, der, extra = self._evaluate(np.asarray(s_mm, dtype=np.float64).reshape(-1))
        tan = der / np.sqrt((der * der).dot(_ONES[der.shape[1]]))[:, None]
        if extra.any():
            pos += extra[:, None] * tan
        return pos, tan

    def _evaluate_inside(self, u: np.ndarray):
        """Positions and xi-derivatives (not normalised) at arc lengths u within [0, length]."""
        knots = self.knots
        idx = np.searchsorted(knots[1:-1], u, side="right")
        start = knots.take(idx)
        xi = (u - start) / (knots.take(idx + 1) - start)
        both = np.matmul(xi[:, None, None] ** _BASIS_POW * _BASIS_MUL, self.coeffs.take(idx, axis=0))
        return both[:, 0], both[:, 1]

    def _evaluate(self, s: np.ndarray):
        """Positions at the clamped arc lengths, xi-derivatives there (not normalised) and the
        distance (n,) beyond the ends (negative before the base)."""
        knots = self.knots
        u = np.minimum(np.maximum(s, 0.0), knots[-1])
        idx = np.searchsorted(knots[1:-1], u, side="right")
        start = knots.take(idx)
        xi = (u - start) / (knots.take(idx + 1) - start)
        # rows [1, xi, xi^2, xi^3] and [0, 1, 2 xi, 3 xi^2] against the (n, 4, dims) coefficients
        basis = xi[:, None, None] ** _BASIS_POW * _BASIS_MUL
        both = np.matmul(basis, self.coeffs.take(idx, axis=0))
        return both[:, 0], both[:, 1], s - u

    def speed(self, s_mm) -> np.ndarray:
        """``|dp/du|`` at ``s_mm``: 1 for an exact arc-length parameter (a diagnostic)."""
        s = np.clip(np.asarray(s_mm, dtype=np.float64).reshape(-1), 0.0, self.knots[-1])
        idx = np.searchsorted(self.knots[1:-1], s, side="right")
        h = self.knots[idx + 1] - self.knots[idx]
        xi = (s - self.knots[idx]) / h
        c = self.coeffs[idx]
        der = c[:, 1] + xi[:, None] * (2.0 * c[:, 2] + 3.0 * xi[:, None] * c[:, 3])
        return np.sqrt((der * der).sum(axis=1)) / h


_BASIS_POW = np.array([[0.0, 1.0, 2.0, 3.0], [0.0, 0.0, 1.0, 2.0]])
_BASIS_MUL = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 1.0, 2.0, 3.0]])
_DERIV_END = np.array([1.0, 2.0, 3.0])
_ONES = {2: np.ones(2), 3: np.ones(3)}


@dataclass(frozen=True)
class _Plan:
    """Constant matrices for K markers and one end condition.

    With intervals ``h`` (K-1,), differences ``dy = p[1:] - p[:-1]`` (K-1, dims) and second
    derivatives ``m`` (K, dims) in mm^-1:

    * the spline system ``A(h) m = R(1/h) dy`` is linear in ``h`` and ``1/h``:
      ``A = A0 + (Ah . h).reshape(K, K)``, right-hand side ``(R * (1/h)) . dy``;
    * with the segment-scaled second derivatives ``N = [h_i^2 m_i ; h_i^2 m_{i+1}]`` (2(K-1), dims)
      every coefficient in the normalised parameter is a constant combination:
      ``coeffs = G0 . p + G1 . N`` (rows segment-major: a, b, c, d);
    * the xi-derivatives at the start, the middle and the end of each segment are
      ``X = E0 . dy + E1 . N`` and Simpson's rule gives the segment lengths ``Sw . |X|``.
    """

    k: int
    A0: np.ndarray
    Ah: np.ndarray
    R: np.ndarray
    Q: np.ndarray       # (2(K-1), K): m -> [m_i ; m_{i+1}]
    Qh: np.ndarray      # (2(K-1), K-1): h^2 -> the matching h_i^2
    G0: np.ndarray
    G1: np.ndarray
    E0: np.ndarray
    E1: np.ndarray
    Sw: np.ndarray
    L: np.ndarray       # (K, K-1): knots = L . h (cumulative sum with a leading 0)


_PLANS: dict[tuple[int, str], _Plan] = {}


def _plan(k: int, end: str) -> _Plan:
    key = (k, end)
    plan = _PLANS.get(key)
    if plan is not None:
        return plan
    s = k - 1                                     # segments
    A0 = np.zeros((k, k))
    Ah = np.zeros((k, k, s))
    R = np.zeros((k, s))
    for i in range(1, k - 1):
        # h[i-1] m[i-1] + 2 (h[i-1] + h[i]) m[i] + h[i] m[i+1] = 6 (dy[i] / h[i] - dy[i-1] / h[i-1])
        Ah[i, i - 1, i - 1] = 1.0
        Ah[i, i, i - 1] = 2.0
        Ah[i, i, i] = 2.0
        Ah[i, i + 1, i] = 1.0
        R[i, i] = 6.0
        R[i, i - 1] = -6.0
    if end == "not-a-knot" and k == 3:
        # one parabola: m0 = m1 = m2
        A0[0, 0], A0[0, 1] = 1.0, -1.0
        A0[2, 2], A0[2, 1] = 1.0, -1.0
    elif end == "not-a-knot" and k > 3:
        # (m1 - m0) / h0 = (m2 - m1) / h1, i.e. h1 m0 - (h0 + h1) m1 + h0 m2 = 0; same at the tip
        Ah[0, 0, 1] = 1.0
        Ah[0, 1, 0] = Ah[0, 1, 1] = -1.0
        Ah[0, 2, 0] = 1.0
        a, b = k - 2, k - 3                 # last interval h[a], the one before h[b]
        Ah[k - 1, k - 3, a] = 1.0
        Ah[k - 1, k - 2, a] = Ah[k - 1, k - 2, b] = -1.0
        Ah[k - 1, k - 1, b] = 1.0
    else:
        # natural (and the straight line through 2 markers): m0 = m_{K-1} = 0
        A0[0, 0] = 1.0
        A0[k - 1, k - 1] = 1.0
    Q = np.zeros((2 * s, k))
    Qh = np.zeros((2 * s, s))
    for i in range(s):
        Q[i, i] = 1.0               # nL_i = h_i^2 m_i
        Q[s + i, i + 1] = 1.0       # nR_i = h_i^2 m_{i+1}
        Qh[i, i] = Qh[s + i, i] = 1.0
    # coefficients in xi: a = p_i, b = dy_i - (2 nL + nR) / 6, c = nL / 2, d = (nR - nL) / 6
    G0 = np.zeros((4 * s, k))
    G1 = np.zeros((4 * s, 2 * s))
    # xi-derivatives: start b, middle dy + (nL - nR) / 24, end dy + nL / 6 + nR / 3
    E0 = np.zeros((3 * s, s))
    E1 = np.zeros((3 * s, 2 * s))
    Sw = np.zeros((s, 3 * s))
    for i in range(s):
        r = 4 * i
        G0[r, i] = 1.0
        G0[r + 1, i + 1], G0[r + 1, i] = 1.0, -1.0
        G1[r + 1, i], G1[r + 1, s + i] = -2.0 / 6.0, -1.0 / 6.0
        G1[r + 2, i] = 0.5
        G1[r + 3, i], G1[r + 3, s + i] = -1.0 / 6.0, 1.0 / 6.0
        E0[i, i] = E0[s + i, i] = E0[2 * s + i, i] = 1.0
        E1[i, i], E1[i, s + i] = -2.0 / 6.0, -1.0 / 6.0
        E1[s + i, i], E1[s + i, s + i] = 1.0 / 24.0, -1.0 / 24.0
        E1[2 * s + i, i], E1[2 * s + i, s + i] = 1.0 / 6.0, 1.0 / 3.0
        Sw[i, i], Sw[i, s + i], Sw[i, 2 * s + i] = 1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0
    L = np.tril(np.ones((k, s)), -1)
    plan = _Plan(k=k, A0=A0, Ah=Ah.reshape(k * k, s), R=R, Q=Q, Qh=Qh, G0=G0, G1=G1,
                 E0=E0, E1=E1, Sw=Sw, L=L)
    _PLANS[key] = plan
    return plan


def _scaled_second_derivatives(plan: _Plan, h: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """N = [h_i^2 m_i ; h_i^2 m_{i+1}] (2(K-1), dims) of the spline with intervals h."""
    k = plan.k
    _, _, m, info = _dgesv(plan.A0 + plan.Ah.dot(h).reshape(k, k), (plan.R * (1.0 / h)).dot(dy))
    if info != 0:
        raise SplineError("degenerate marker spacing: the spline system is singular")
    return plan.Q.dot(m) * plan.Qh.dot(h * h)[:, None]


def fit_spline(points_mm, end_condition: str = "not-a-knot", refinements: int = 1) -> ArcLengthSpline:
    """The arc-length spline through ``points_mm`` (K, 2|3), ordered base to tip.

    ``refinements``: re-parameterisations by the integrated arc length after the chord-length fit.
    0 keeps the chord-length parameter; 1 (the default) brings every knot to within ~3e-3 mm of the
    arc length of the final curve at 0.45 rad of bending per segment, and a second one moves the
    knots by less than 1e-3 mm more (see the tests)."""
    p = np.asarray(points_mm, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise SplineError(f"markers must be a (K, 2) or (K, 3) array, got shape {p.shape}")
    k = p.shape[0]
    if k < 2:
        raise SplineError(f"a spline needs at least 2 markers, got {k}")
    plan = _PLANS.get((k, end_condition))
    if plan is None:
        if end_condition not in END_CONDITIONS:
            raise SplineError(f"end_condition must be one of {END_CONDITIONS}, got {end_condition!r}")
        plan = _plan(k, end_condition)
    dy = p[1:] - p[:-1]
    ones = _ONES[p.shape[1]]
    h = np.sqrt((dy * dy).dot(ones))
    if not min(h.tolist()) > 1e-9:          # also catches NaN
        if not np.isfinite(p).all():
            raise SplineError("markers contain NaN or infinity")
        raise SplineError("two consecutive markers coincide: no arc-length parameter")
    n = _scaled_second_derivatives(plan, h, dy)
    for _ in range(refinements):
        x = plan.E0.dot(dy) + plan.E1.dot(n)
        h = plan.Sw.dot(np.sqrt((x * x).dot(ones)))
        n = _scaled_second_derivatives(plan, h, dy)
    coeffs = plan.G0.dot(p) + plan.G1.dot(n)
    return ArcLengthSpline(knots=plan.L.dot(h), coeffs=coeffs.reshape(k - 1, 4, p.shape[1]))
