"""Reference sequences: seeded, in range, piecewise constant, both directions."""

import numpy as np
import pytest

from softtwin.station.references import ReferenceConfig, ReferenceSequence


def test_pseudo_random_is_seeded_in_range_and_holds():
    cfg = ReferenceConfig(low_bar=0.2, high_bar=1.4, hold_s=(1.0, 3.0), seed=5)
    a = [ReferenceSequence(cfg).at(t) for t in np.arange(0, 120, 0.1)]
    b = [ReferenceSequence(cfg).at(t) for t in np.arange(0, 120, 0.1)]
    c = [ReferenceSequence(ReferenceConfig(low_bar=0.2, high_bar=1.4, hold_s=(1.0, 3.0), seed=6)).at(t)
         for t in np.arange(0, 120, 0.1)]
    assert a == b and a != c
    assert min(a) >= 0.2 and max(a) <= 1.4
    changes = np.flatnonzero(np.diff(a)) + 1
    holds = np.diff(changes) * 0.1
    assert holds.min() >= 1.0 - 0.11 and holds.max() <= 3.0 + 0.11
    d = np.diff(a)
    assert (d > 0).sum() > 5 and (d < 0).sum() > 5   # loading and unloading
    seq = ReferenceSequence(cfg)
    assert seq.at(50.0) == a[500] and seq.at(0.0) == a[0]   # random access, any order


def test_staircase_up_and_down():
    seq = ReferenceSequence(ReferenceConfig(kind="steps", low_bar=0.0, high_bar=1.0, steps=4, step_hold_s=2.0))
    assert [seq.at(t) for t in range(0, 20, 2)] == [0.0, 0.25, 0.5, 0.75, 1.0, 0.75, 0.5, 0.25, 0.0, 0.25]


@pytest.mark.parametrize("kwargs", [dict(kind="sine"), dict(low_bar=1.0, high_bar=0.5), dict(low_bar=-1),
                                    dict(hold_s=(0, 1)), dict(hold_s=(3, 1)), dict(steps=0),
                                    dict(high_bar=float("nan"))])
def test_bad_reference_configs(kwargs):
    with pytest.raises(ValueError):
        ReferenceConfig(**kwargs)


def test_bad_time():
    with pytest.raises(ValueError):
        ReferenceSequence().at(-1.0)
