"""The elastic rod (the default bend model): loads, curvature inside a bellow, contact, markers off the boundaries."""

import numpy as np
import pytest

from softtwin.sim.kinematics import Kinematics, Obstacle
from softtwin.sim.loads import Load, LoadConfig, sample_load


@pytest.fixture(scope="module")
def rod(profile):
    return Kinematics(profile)


def _length(points):
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def test_free_rod_follows_the_bending_curve_and_keeps_its_length(profile, rod):
    s = rod.solve(60.0)
    np.testing.assert_allclose(s.angles_rad, rod.free_angles(60.0), atol=1e-12)
    assert _length(s.layer_mm) == pytest.approx(profile.actuator.length_mm, rel=1e-4)
    assert np.diff(s.layer_s_mm).max() <= 1.0 + 1e-9          # the dense truth: 1 mm spacing


def test_curvature_varies_inside_a_bellow(rod):
    phi = rod.solve(60.0).element_angles_rad.reshape(rod.n, -1)
    assert (phi.max(1) / phi.min(1)).min() > 1.2              # the bellow's middle bends more than its rings


def test_tip_load_magnitude(profile, rod):
    """The documented stiffness: 0.35 N across the straight actuator's tip moves it about 15-20 mm."""
    load = Load("tip", (profile.actuator.length_mm,), ((0.0, -0.35),))
    s = rod.solve(0.0, None, (load,))
    assert 12.0 < -s.layer_mm[-1, 1] < 25.0
    assert _length(s.layer_mm) == pytest.approx(profile.actuator.length_mm, rel=1e-4)
    # pressure stiffens the bellows: the same load moves the inflated tip less
    free, loaded = rod.solve(80.0), rod.solve(80.0, None, (load,))
    assert 0 < np.linalg.norm(loaded.layer_mm[-1] - free.layer_mm[-1]) < -s.layer_mm[-1, 1]


def test_loads_make_shapes_the_bellow_angles_alone_do_not_fix(profile, rod):
    """At one pressure, random loads move the bellow angles in more than one direction."""
    rng = np.random.default_rng(0)
    a = profile.actuator
    shapes = []
    for _ in range(30):
        p = 50.0
        free = rod.free_angles(p)
        ld = sample_load(rng, a.base_length_mm, a.length_mm, lambda s, f=free: rod.positions_at(f, s)[1][0],
                         LoadConfig())
        shapes.append(rod.solve(p, None, (ld,)).angles_rad)
    sv = np.linalg.svd(np.array(shapes) - np.mean(shapes, 0), compute_uv=False)
    assert sv[1] / sv[0] > 0.1


def test_wall_contact_is_held_with_a_force(rod):
    wall = Obstacle("wall", (0.0, 40.0), normal=(0.0, -1.0))
    s = rod.solve(90.0, wall)
    assert s.contact and 0.5 < s.contact_force_n < 20.0
    assert s.layer_mm[:, 1].max() <= 40.0 + 0.1               # penalty: sinks < 0.1 mm
    assert not rod.solve(20.0, wall).contact


def test_markers_sit_near_not_at_the_boundaries(profile, rod):
    nominal = np.array(profile.markers.rest_s_mm)
    off = rod.marker_s_mm - nominal
    assert off[0] == 0.0 and 0.05 < np.abs(off[1:]).max() < 3.0
    assert 0 < np.abs(rod.measured_marker_s_mm - rod.marker_s_mm)[1:].max() < 1.0
    other = Kinematics(profile, rod.config.__class__(unit_seed=7))
    assert not np.allclose(other.marker_s_mm, rod.marker_s_mm)
