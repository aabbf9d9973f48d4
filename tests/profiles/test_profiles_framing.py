"""The viewers' framing: the envelope of the body over its bending range, and an eye that sees all of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softtwin.profiles import load_profile
from softtwin.profiles.framing import BendingRange, bending_range, centreline_mm, envelope_mm, frame


@pytest.mark.parametrize("name", ["bellows-finger", "flex-finger"])
def test_envelope_holds_the_centreline_at_every_bend_and_the_eye_sees_it(name):
    r = bending_range(load_profile(name))
    lo, hi = envelope_mm(r)
    for bend in np.linspace(0.0, r.max_bend_rad, 7):
        line = centreline_mm(r, bend)
        # chords of the arc
        assert np.isclose(np.linalg.norm(np.diff(line, axis=0), axis=1).sum(), r.length_mm, rtol=3e-3)
        assert (line >= lo[:2]).all() and (line <= hi[:2]).all()
    f = frame(r, fov_y_deg=55.0, aspect=1.0)
    assert f.up == (0.0, 1.0, 0.0) and f.eye_mm[:2] == f.target_mm[:2]  # on +z: perpendicular to x-y
    d = f.eye_mm[2] - hi[2]
    half = math.tan(math.radians(55.0) / 2) * d  # what the view spans at the box's front face, either way
    for k in (0, 1):
        assert f.target_mm[k] - half <= lo[k] and hi[k] <= f.target_mm[k] + half


def test_a_fully_bent_bellows_finger_curls_up_into_positive_y():
    r = bending_range(load_profile("bellows-finger"))
    tip = centreline_mm(r, r.max_bend_rad)[-1]
    assert tip[1] > 40 and tip[0] < r.length_mm


@pytest.mark.parametrize("kwargs", [dict(bend_start_mm=50, bend_end_mm=40, length_mm=100, max_bend_rad=1,
                                         thickness_mm=10),
                                    dict(bend_start_mm=0, bend_end_mm=40, length_mm=30, max_bend_rad=1,
                                         thickness_mm=10),
                                    dict(bend_start_mm=0, bend_end_mm=40, length_mm=100, max_bend_rad=0,
                                         thickness_mm=10)])
def test_bad_ranges_are_refused(kwargs):
    with pytest.raises(ValueError):
        BendingRange(**kwargs)


def test_bad_fields_of_view_are_refused():
    r = bending_range(load_profile("bellows-finger"))
    for kw in (dict(fov_y_deg=0), dict(fov_y_deg=180), dict(aspect=0), dict(margin=0.5)):
        with pytest.raises(ValueError):
            frame(r, **kw)
