"""The arc-length spline against scipy and against curves with known arc length."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from softtwin.shape.spline import SplineError, fit_spline

S = np.array([0.0, 17.0, 34.0, 51.0, 68.0, 85.0])     # bellows-finger markers, relative to marker 0


def arc(radius, s=S, x0=15.0):
    return np.c_[x0 + radius * np.sin(s / radius), radius * (1.0 - np.cos(s / radius))]


@pytest.mark.parametrize("end", ["not-a-knot", "natural"])
@pytest.mark.parametrize("n", [2, 3, 4, 6, 9])
def test_chord_length_fit_matches_scipy(end, n):
    rng = np.random.default_rng(n)
    p = np.cumsum(rng.uniform(5, 20, size=(n, 2)), axis=0)
    sp = fit_spline(p, end, refinements=0)
    ref = CubicSpline(sp.knots, p, bc_type=end if n > 2 else "not-a-knot")
    u = np.linspace(0, sp.length_mm, 57)
    pos, tan = sp.evaluate(u)
    np.testing.assert_allclose(pos, ref(u), atol=1e-9)
    d = ref(u, 1)
    np.testing.assert_allclose(tan, d / np.linalg.norm(d, axis=1)[:, None], atol=1e-9)


def test_knots_interpolate_the_markers_in_2d_and_3d():
    rng = np.random.default_rng(1)
    for dims in (2, 3):
        p = np.cumsum(rng.uniform(5, 20, size=(6, dims)), axis=0)
        sp = fit_spline(p)
        assert sp.dims == dims
        pos, tan = sp.evaluate(sp.knots)
        np.testing.assert_allclose(pos, p, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(tan, axis=1), 1.0, atol=1e-12)


def true_arc_lengths(sp, n=40001):
    fine = np.linspace(0.0, sp.length_mm, n)
    pts, _ = sp.evaluate(fine)
    cum = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
    return np.interp(sp.knots, fine, cum)


@pytest.mark.parametrize("radius", [40.0, 100.0, 1e4])
def test_refinement_makes_knots_the_arc_length(radius):
    p = arc(radius)
    chord = fit_spline(p, refinements=0)
    one = fit_spline(p, refinements=1)
    two = fit_spline(p, refinements=2)
    # chord-length knots are off by up to 0.65 mm on the tightest arc; one refinement: < 3e-3 mm
    assert np.abs(true_arc_lengths(one) - one.knots).max() < 3e-3
    assert np.abs(true_arc_lengths(two) - two.knots).max() < 3e-3
    assert np.abs(one.knots - two.knots).max() < 1e-3
    assert np.abs(true_arc_lengths(one) - one.knots).max() <= np.abs(true_arc_lengths(chord) - chord.knots).max()
    # the parameter is arc length between the knots too: |dp/du| stays within 0.6 % of 1
    assert np.abs(one.speed(np.linspace(0, one.length_mm, 500)) - 1.0).max() < 6e-3
    # and the markers on a circle sit at their true arc lengths
    np.testing.assert_allclose(one.knots, S, atol=0.02)


def test_straight_markers_give_exact_arc_length_and_tangent():
    p = np.c_[15.0 + S, np.zeros(6)]
    sp = fit_spline(p)
    np.testing.assert_allclose(sp.knots, S, atol=1e-12)
    pos, tan = sp.evaluate([0.0, 10.0, 42.5, 85.0])
    np.testing.assert_allclose(pos, [[15, 0], [25, 0], [57.5, 0], [100, 0]], atol=1e-12)
    np.testing.assert_allclose(tan, [[1, 0]] * 4, atol=1e-12)


def test_beyond_the_ends_continues_straight_along_the_end_tangent():
    sp = fit_spline(arc(50.0))
    (p_end,), (t_end,) = sp.evaluate([sp.length_mm])
    (p_out,), (t_out,) = sp.evaluate([sp.length_mm + 10.0])
    np.testing.assert_allclose(p_out, p_end + 10.0 * t_end, atol=1e-12)
    np.testing.assert_allclose(t_out, t_end, atol=1e-12)
    (p0,), (t0,) = sp.evaluate([0.0])
    (pm,), _ = sp.evaluate([-5.0])
    np.testing.assert_allclose(pm, p0 - 5.0 * t0, atol=1e-12)


def test_not_a_knot_follows_an_arc_better_than_natural():
    p = arc(40.0)
    for end, limit in (("not-a-knot", 0.015), ("natural", 0.2)):
        _, tan = fit_spline(p, end).evaluate(S)
        err = np.abs(np.arctan2(tan[:, 1], tan[:, 0]) - S / 40.0).max()
        assert err < limit
    _, t_nak = fit_spline(p, "not-a-knot").evaluate(S)
    _, t_nat = fit_spline(p, "natural").evaluate(S)
    e_nak = np.abs(np.arctan2(t_nak[:, 1], t_nak[:, 0]) - S / 40.0).max()
    e_nat = np.abs(np.arctan2(t_nat[:, 1], t_nat[:, 0]) - S / 40.0).max()
    assert e_nak < e_nat / 5


@pytest.mark.parametrize("bad, match", [
    (np.zeros((1, 2)), "at least 2"),
    (np.zeros((6, 4)), r"\(K, 2\) or \(K, 3\)"),
    (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), "coincide"),
    (np.array([[0.0, 0.0], [np.nan, 0.0], [2.0, 0.0]]), "NaN"),
])
def test_bad_markers_are_refused(bad, match):
    with pytest.raises(SplineError, match=match):
        fit_spline(bad)


def test_unknown_end_condition():
    with pytest.raises(SplineError, match="end_condition"):
        fit_spline(arc(40.0), "clamped")
