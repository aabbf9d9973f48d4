"""Honest train/validation/test splits (pure).

Frames of one recorded configuration (and neighbouring configurations of one session) are
correlated: a random split of frames puts near-copies of the test frames in the training set and
reports an error the model will not have on a new session. So a dataset that says which
configuration and session each row comes from is split by groups:

- ``blocks``: the configurations, in recording order, are cut into ``n_blocks`` contiguous
  blocks, and whole blocks are dealt to the parts (seeded, sizes by the fractions);
- ``sessions`` (several sessions): whole sessions go to the parts; with two, the first is cut
  into blocks for training and validation and the second is the test set;
- ``random``: a seeded permutation of rows (MATLAB ``dividerand``), only for a dataset of
  independent rows (the virtual actuator's: every row its own configuration).
"""

from __future__ import annotations

import numpy as np

from softtwin.errors import SofttwinError

METHODS = ("auto", "blocks", "sessions", "random")
PARTS = ("train", "validation", "test")


class SplitError(SofttwinError, ValueError):
    """A split that cannot be made honestly (too few groups, random on correlated rows)."""


def _deal(n_units: int, fractions, rng) -> list[np.ndarray]:
    """Unit indices for each part: sizes by the fractions (each non-empty part at least one unit)."""
    if n_units < 3:
        raise SplitError(f"{n_units} groups cannot make a train/validation/test split; record more configurations")
    sizes = [int(round(n_units * f)) for f in fractions[1:]]
    sizes = [max(1, s) if f > 0 else 0 for s, f in zip(sizes, fractions[1:])]
    n_train = n_units - sum(sizes)
    if n_train < 1:
        raise SplitError(f"{n_units} groups leave none for training")
    perm = rng.permutation(n_units)
    out, start = [], 0
    for size in (n_train, *sizes):
        out.append(np.sort(perm[start:start + size]))
        start += size
    return out


def block_split(configuration: np.ndarray, fractions=(0.70, 0.15, 0.15), seed: int = 0,
                n_blocks: int = 20) -> tuple[dict[str, np.ndarray], dict]:
    """Row indices per part; no configuration is in two parts. Also the blocks' configurations (for the card)."""
    cfg = np.asarray(configuration, dtype=np.int64)
    order = list(dict.fromkeys(cfg.tolist()))          # configurations in recording order
    n = min(n_blocks, len(order))
    edges = np.linspace(0, len(order), n + 1).round().astype(int)
    blocks = [order[edges[i]:edges[i + 1]] for i in range(n)]
    parts = _deal(n, fractions, np.random.default_rng(int(seed)))
    out, info = {}, {}
    for name, units in zip(PARTS, parts):
        members = [c for u in units for c in blocks[u]]
        out[name] = np.flatnonzero(np.isin(cfg, members))
        info[name] = {"blocks": [int(u) for u in units], "configurations": len(members)}
    return out, {"n_blocks": n, "configurations": len(order), "parts": info}


def session_split(session: np.ndarray, configuration: np.ndarray, fractions=(0.70, 0.15, 0.15), seed: int = 0,
                  n_blocks: int = 20) -> tuple[dict[str, np.ndarray], dict]:
    ses = np.asarray(session, dtype=np.int64)
    ids = list(dict.fromkeys(ses.tolist()))
    if len(ids) == 2:
        first = np.flatnonzero(ses == ids[0])
        tv, info = _two_part(np.asarray(configuration)[first], seed, n_blocks)
        return ({"train": first[tv["train"]], "validation": first[tv["validation"]],
                 "test": np.flatnonzero(ses == ids[1])},
                {"sessions": ids, "test_session": ids[1], "first_session": info})
    parts = _deal(len(ids), fractions, np.random.default_rng(int(seed)))
    out = {name: np.flatnonzero(np.isin(ses, [ids[u] for u in units])) for name, units in zip(PARTS, parts)}
    return out, {"sessions": ids, "parts": {name: [ids[u] for u in units] for name, units in zip(PARTS, parts)}}


def _two_part(configuration: np.ndarray, seed: int, n_blocks: int) -> tuple[dict[str, np.ndarray], dict]:
    """Training and validation blocks of one session (about 82/18, as 70/15 of the whole)."""
    cfg = np.asarray(configuration, dtype=np.int64)
    order = list(dict.fromkeys(cfg.tolist()))
    n = min(n_blocks, len(order))
    if n < 2:
        raise SplitError("the training session has fewer than 2 configurations")
    edges = np.linspace(0, len(order), n + 1).round().astype(int)
    blocks = [order[edges[i]:edges[i + 1]] for i in range(n)]
    perm = np.random.default_rng(int(seed)).permutation(n)
    n_val = max(1, int(round(n * 0.18)))
    val = [c for u in perm[:n_val] for c in blocks[u]]
    return ({"train": np.flatnonzero(~np.isin(cfg, val)), "validation": np.flatnonzero(np.isin(cfg, val))},
            {"n_blocks": n, "validation_blocks": sorted(int(u) for u in perm[:n_val])})


def random_split(n: int, seed: int = 0, fractions=(0.70, 0.15, 0.15)) -> dict[str, np.ndarray]:
    """Seeded random train/validation/test row indices (sorted within each part)."""
    if n < 1:
        raise SplitError("an empty dataset cannot be split")
    n_val = int(round(n * fractions[1]))
    n_test = int(round(n * fractions[2]))
    n_train = n - n_val - n_test
    if n_train < 2:
        raise SplitError(f"{n} samples leave {n_train} for training; at least 2 are needed")
    perm = np.random.default_rng(int(seed)).permutation(n)
    return {"train": np.sort(perm[:n_train]), "validation": np.sort(perm[n_train:n_train + n_val]),
            "test": np.sort(perm[n_train + n_val:])}


def choose_method(method: str, configuration: np.ndarray | None, session: np.ndarray | None) -> str:
    """`auto` -> random for independent rows, sessions for several sessions, else blocks; refuses a
    random split of correlated rows."""
    if method not in METHODS:
        raise SplitError(f"split must be one of {', '.join(METHODS)}, got {method!r}")
    grouped = configuration is not None
    several = session is not None and len(np.unique(session)) > 1
    if method == "auto":
        return "random" if not grouped else ("sessions" if several else "blocks")
    if method == "random" and grouped:
        raise SplitError("a random split of recorded frames leaks (frames of one configuration are near-copies); "
                         "this dataset is split by --split blocks or sessions")
    if method in ("blocks", "sessions") and not grouped:
        raise SplitError(f"--split {method} needs a dataset that says each row's configuration "
                         "(softtwin dataset --from); this one has independent rows: use --split random")
    if method == "sessions" and not several:
        raise SplitError("--split sessions needs a dataset of several sessions (softtwin dataset --from A.mcap B.mcap)")
    return method


DESCRIPTIONS = {
    "random": "seeded random permutation of rows (MATLAB dividerand): rows are independent configurations",
    "blocks": "contiguous blocks of configurations in recording order, whole blocks dealt to the parts (seeded); "
              "no configuration is in two parts",
    "sessions": "whole sessions dealt to the parts (with two: the first split into blocks for training and "
                "validation, the second is the test set)",
}


def make_split(method: str, n: int, configuration, session, fractions, seed: int) -> tuple[str, dict, dict]:
    """(method used, row indices per part, details for the card)."""
    used = choose_method(method, configuration, session)
    if used == "random":
        return used, random_split(n, seed, fractions), {}
    if used == "blocks":
        parts, info = block_split(configuration, fractions, seed)
        return used, parts, info
    parts, info = session_split(session, configuration, fractions, seed)
    return used, parts, info
