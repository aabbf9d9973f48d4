import numpy as np
import pytest

from softtwin.model.dataset import load_dataset
from softtwin.sim.dataset import make_calibration_dataset, write_calibration_dataset


@pytest.fixture(scope="module")
def ds(profile):
    return make_calibration_dataset(profile, n=500, seed=0)


def test_shape_and_names(profile, ds):
    assert ds.inputs.shape == (500, 16) and ds.targets.shape == (500, 12)
    assert list(ds.input_names) == profile.sensors.channel_names
    assert ds.target_names[:4] == ("m0.x", "m0.y", "m1.x", "m1.y") and ds.target_names[-1] == "m5.y"
    assert ds.pose_names == tuple(f"bellow_{k}.rz_rad" for k in range(1, 6))
    assert ds.pose_targets.shape == (500, 5) and ds.contact.shape == (500,)
    assert ds.meta["seed"] == 0 and ds.meta["profile"] == "bellows-finger"
    np.testing.assert_allclose(ds.targets[:, :2], [[15.0, 0.0]] * 500)      # fixed base marker
    assert np.all(ds.inputs == np.rint(ds.inputs)) and ds.inputs.min() >= 0 and ds.inputs.max() <= 65535


def test_contact_fraction(ds):
    # 30 % of the configurations get an obstacle; on the elastic rod about 17 % end in contact (the
    # finger slips past a frictionless rod near its tip, a load can lift it off): the first simulator's
    # obstacles always held, so the lower bound was 0.2
    assert 0.12 < ds.contact.mean() < 0.36


def test_deterministic(profile, ds):
    again = make_calibration_dataset(profile, n=500, seed=0)
    assert again.sha256() == ds.sha256()
    other = make_calibration_dataset(profile, n=50, seed=1)
    assert not np.array_equal(other.inputs, ds.inputs[:50])


def test_write_and_load(tmp_path, profile):
    path = tmp_path / "cal.npz"
    ds = write_calibration_dataset(path, profile, n=40, seed=3)
    back = load_dataset(path)
    assert back.sha256() == ds.sha256() and back.meta["seed"] == 3
    np.testing.assert_array_equal(back.contact, ds.contact)


def test_counts_are_informative_for_markers(profile, ds):
    """A cubic regression from the 16 counts already reaches well under 1 mm marker RMSE on
    held-out configurations including contact: the 16-10-12 network has something to learn."""
    test = make_calibration_dataset(profile, n=150, seed=11)
    lo, hi = ds.inputs.min(0), ds.inputs.max(0)

    def feats(x):
        z = 2 * (x - lo) / (hi - lo) - 1
        iu = np.triu_indices(z.shape[1])
        return np.c_[np.ones(len(z)), z, (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]], z ** 3]

    f = feats(ds.inputs)
    w = np.linalg.solve(f.T @ f + 1e-6 * len(f) * np.eye(f.shape[1]), f.T @ ds.targets)
    err = (feats(test.inputs) @ w - test.targets).reshape(len(test), -1, 2)
    per_marker = np.sqrt((err ** 2).sum(-1))
    assert test.contact.sum() > 15      # 17 % of configurations end in contact on the rod (was > 20)
    assert np.sqrt((per_marker ** 2).mean()) < 0.6
    assert np.sqrt((per_marker[test.contact] ** 2).mean()) < 0.8
