"""Honest splits: whole configurations (blocks) or sessions per part; random only for independent rows."""

from __future__ import annotations

import numpy as np
import pytest

from softtwin.model.split import SplitError, block_split, choose_method, make_split, session_split


def frames_of(configurations: int, per: int = 7) -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.repeat(np.arange(configurations), rng.integers(1, per + 1, size=configurations))


@pytest.mark.parametrize("n_configurations", [3, 25, 200])
def test_no_configuration_is_in_two_parts_and_every_row_is_somewhere(n_configurations):
    cfg = frames_of(n_configurations)
    parts, info = block_split(cfg, seed=1)
    seen = [set(cfg[idx].tolist()) for idx in parts.values()]
    assert all(not (a & b) for i, a in enumerate(seen) for b in seen[i + 1:])
    assert sorted(np.concatenate(list(parts.values())).tolist()) == list(range(len(cfg)))
    assert all(len(idx) for idx in parts.values())
    assert info["configurations"] == n_configurations


def test_blocks_are_contiguous_runs_of_configurations():
    cfg = frames_of(100)
    parts, info = block_split(cfg, seed=0, n_blocks=10)
    assert info["n_blocks"] == 10
    for idx in parts.values():
        configs = sorted(set(cfg[idx].tolist()))
        runs = np.split(configs, np.flatnonzero(np.diff(configs) != 1) + 1)
        assert all(len(r) >= 10 for r in runs), "a part holds a block cut short"
    sizes = {k: len(set(cfg[v].tolist())) for k, v in parts.items()}
    assert sizes == {"train": 60, "validation": 20, "test": 20}      # whole blocks of 10: 6/2/2


def test_session_split_keeps_sessions_whole():
    session = np.repeat([0, 1, 2, 3], 30)
    cfg = np.tile(np.repeat(np.arange(10), 3), 4)
    parts, info = session_split(session, cfg, seed=0)
    per_part = [set(session[idx].tolist()) for idx in parts.values()]
    assert all(not (a & b) for i, a in enumerate(per_part) for b in per_part[i + 1:])
    two, info2 = session_split(np.repeat([0, 1], 30), np.tile(np.repeat(np.arange(10), 3), 2), seed=0)
    assert set(np.repeat([0, 1], 30)[two["test"]].tolist()) == {1}
    assert not set(cfg[two["train"]].tolist()) & set(cfg[two["validation"]].tolist())


def test_auto_picks_random_only_for_independent_rows():
    assert choose_method("auto", None, None) == "random"
    assert choose_method("auto", frames_of(10), np.zeros(30, dtype=int)) == "blocks"
    assert choose_method("auto", frames_of(10), np.repeat([0, 1, 2], 10)) == "sessions"
    with pytest.raises(SplitError, match="leaks"):
        choose_method("random", frames_of(10), None)
    with pytest.raises(SplitError, match="independent rows"):
        choose_method("blocks", None, None)
    with pytest.raises(SplitError, match="several sessions"):
        choose_method("sessions", frames_of(10), None)


def test_too_few_configurations_is_a_clear_error():
    with pytest.raises(SplitError, match="2 groups"):
        make_split("blocks", 10, np.repeat([0, 1], 5), None, (0.7, 0.15, 0.15), 0)
