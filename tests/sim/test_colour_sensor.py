import numpy as np

from softtwin.sim.colour_sensor import ColourSensorModel, SensorConfig


def _model(profile, kin, **kw):
    return ColourSensorModel(profile, kin.theta_max, SensorConfig(**kw))


def _random_angles(kin, n, rng):
    free = kin.free_angles(rng.uniform(0, 90, n))
    return free * rng.uniform(0.0, 1.0, free.shape) ** 0.3   # free and contact-like configurations


def test_counts_in_hardware_and_profile_ranges(profile, kin):
    rng = np.random.default_rng(0)
    cs = _model(profile, kin)
    counts, flags = cs.read_batch(_random_angles(kin, 5000, rng), rng)
    assert counts.dtype == np.uint16 and counts.shape == (5000, 16)
    lo, hi = cs.range_lo, cs.range_hi
    good = counts[~flags].astype(float)
    inside = (good >= lo) & (good <= hi)
    assert inside.mean() > 0.995
    assert inside.all(axis=0).mean() >= 0.75 or inside.mean(axis=0).min() > 0.98


def test_expected_counts_span_the_profile_ranges(profile, kin):
    cs = _model(profile, kin)
    ex = cs.expected(kin.free_angles(np.linspace(0, 90, 200)))
    span = (ex.max(0) - ex.min(0)) / (cs.range_hi - cs.range_lo)
    assert np.all(span > 0.5)                       # every channel carries the bending
    assert np.all(ex >= cs.range_lo) and np.all(ex <= cs.range_hi)


def test_local_bending_with_crosstalk(profile, kin):
    cs = _model(profile, kin)
    assert cs.weights.shape == (4, 5)
    own = cs.weights[np.arange(4), np.arange(4)]
    np.testing.assert_allclose(own, 1.0)
    assert 0.05 < cs.weights[1, 0] < 0.2 and 0.05 < cs.weights[3, 4] < 0.2
    # bending only bellow 5 (no sensor in it) still moves sensor 3 a little, sensor 0 not at all
    a = np.zeros(5)
    b = a.copy()
    b[4] = 0.4
    d = np.abs(cs.expected(b) - cs.expected(a)).reshape(4, 4)
    assert d[0].max() == 0 and d[3].max() > 5


def test_shot_noise_variance_grows_with_counts(profile, kin):
    rng = np.random.default_rng(1)
    cs = _model(profile, kin, outlier_rate=0.0)
    a = np.repeat(kin.free_angles(45.0)[None], 20000, axis=0)
    counts, _ = cs.read_batch(a, rng)
    mean = cs.expected(a[0])
    var = counts.astype(float).var(axis=0)
    expected = cs.config.shot_gain * mean + cs.config.read_noise_counts ** 2 + 1 / 12
    np.testing.assert_allclose(var, expected, rtol=0.08)
    np.testing.assert_allclose(counts.mean(axis=0), mean, atol=0.5)


def test_outliers_are_rare_and_far_out_of_range(profile, kin):
    rng = np.random.default_rng(2)
    cs = _model(profile, kin)
    counts, flags = cs.read_batch(_random_angles(kin, 50000, rng), rng)
    assert 0.001 < flags.mean() < 0.003
    c = counts[flags].astype(float)
    far = (c < cs.range_lo - 300) | (c > cs.range_hi * 1.5)
    assert far.sum(axis=1).min() == 1               # exactly one bad channel per outlier sample
    clean = counts[~flags].astype(float)
    assert not ((clean < cs.range_lo - 300) | (clean > cs.range_hi * 1.5)).any()
    assert counts.max() <= 65535


def test_single_read_matches_batch_statistics(profile, kin):
    rng = np.random.default_rng(3)
    cs = _model(profile, kin, outlier_rate=0.0)
    c, flag = cs.read(kin.free_angles(30.0), rng)
    assert c.shape == (16,) and c.dtype == np.uint16 and not flag
    assert np.abs(c - cs.expected(kin.free_angles(30.0))).max() < 100
