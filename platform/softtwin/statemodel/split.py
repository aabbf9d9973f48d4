"""Split by time into train / validation / held-out test blocks, and the normalisation.

The recordings are put end to end in time order and cut into three contiguous blocks (70 / 15 / 15 %
by default). Neighbouring samples are strongly correlated (10 Hz against a ~3 s closed loop), so a
random split would leak; `gap_samples` at the start of the validation and test blocks belong to no
block, so no training window ends right before an evaluated sample. The normalisation is computed
on the training block only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softtwin.errors import ConfigError
from softtwin.statemodel.dataset import DatasetError, Series


@dataclass(frozen=True)
class Piece:
    """A run of consecutive samples over which the model's state is carried."""

    t_ns: np.ndarray
    inputs: np.ndarray
    target: np.ndarray
    truth: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def n_targets(self) -> int:
        return int(np.isfinite(self.target).sum())


@dataclass(frozen=True)
class Block:
    name: str
    pieces: tuple[Piece, ...]

    @property
    def n_samples(self) -> int:
        return sum(len(p) for p in self.pieces)

    @property
    def n_targets(self) -> int:
        return sum(p.n_targets for p in self.pieces)

    def cat(self, field: str) -> np.ndarray:
        parts = [getattr(p, field) for p in self.pieces]
        return np.concatenate(parts) if parts else np.zeros(0)


@dataclass(frozen=True)
class SplitConfig:
    train_fraction: float = 0.70
    validation_fraction: float = 0.15
    gap_samples: int = 20
    min_train_targets: int = 200
    min_eval_targets: int = 30

    def __post_init__(self) -> None:
        if not (0 < self.train_fraction < 1 and 0 < self.validation_fraction < 1
                and self.train_fraction + self.validation_fraction < 1):
            raise ConfigError("train and validation fractions must be in (0, 1) and leave room for a test block")
        if self.gap_samples < 0:
            raise ConfigError("gap_samples must be >= 0")


@dataclass(frozen=True)
class Split:
    train: Block
    validation: Block
    test: Block

    def blocks(self) -> tuple[Block, Block, Block]:
        return self.train, self.validation, self.test


@dataclass(frozen=True)
class Normaliser:
    """Inputs and target to zero mean, unit spread, with the training block's statistics."""

    input_mean: tuple[float, float]
    input_std: tuple[float, float]
    target_mean: float
    target_std: float

    @classmethod
    def fit(cls, block: Block) -> "Normaliser":
        x = np.concatenate([p.inputs for p in block.pieces])
        y = block.cat("target")
        y = y[np.isfinite(y)]
        sx = x.std(axis=0)
        sy = float(y.std())
        if not (sx > 0).all():
            raise DatasetError("pressure or strain is constant over the training block: nothing to learn from")
        if not sy > 0:
            raise DatasetError("the curvature is constant over the training block: nothing to learn")
        return cls(tuple(map(float, x.mean(axis=0))), tuple(map(float, sx)), float(y.mean()), sy)

    def inputs(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x) - np.asarray(self.input_mean)) / np.asarray(self.input_std)

    def target(self, y: np.ndarray) -> np.ndarray:
        return (np.asarray(y) - self.target_mean) / self.target_std

    def as_dict(self) -> dict:
        return {"input_mean": list(self.input_mean), "input_std": list(self.input_std),
                "target_mean": self.target_mean, "target_std": self.target_std}


def _pieces(series: Series, lo: int, hi: int) -> list[Piece]:
    out = []
    ids = series.piece[lo:hi]
    for pid in np.unique(ids):
        sel = np.nonzero(ids == pid)[0] + lo
        a, b = int(sel[0]), int(sel[-1]) + 1
        out.append(Piece(series.t_ns[a:b], series.inputs[a:b], series.curvature_per_mm[a:b],
                         series.truth_per_mm[a:b], series.status[a:b]))
    return out


def split_by_time(series: list[Series], config: SplitConfig = SplitConfig()) -> Split:
    """Cut the recordings (in time order, end to end) into train / validation / test blocks."""
    ordered = sorted((s for s in series if len(s)), key=lambda s: int(s.t_ns[0]))
    total = sum(len(s) for s in ordered)
    if total == 0:
        raise DatasetError("the recordings hold no usable sensor frames")
    cut_val = int(round(total * config.train_fraction))
    cut_test = int(round(total * (config.train_fraction + config.validation_fraction)))
    bounds = {"train": (0, cut_val), "validation": (cut_val + config.gap_samples, cut_test),
              "test": (cut_test + config.gap_samples, total)}
    blocks = {}
    for name, (glo, ghi) in bounds.items():
        pieces, offset = [], 0
        for s in ordered:
            lo, hi = max(glo - offset, 0), min(ghi - offset, len(s))
            if lo < hi:
                pieces.extend(_pieces(s, lo, hi))
            offset += len(s)
        blocks[name] = Block(name, tuple(pieces))
    split = Split(blocks["train"], blocks["validation"], blocks["test"])
    need = {"train": config.min_train_targets, "validation": config.min_eval_targets,
            "test": config.min_eval_targets}
    for b in split.blocks():
        if b.n_targets < need[b.name]:
            total_targets = sum(int(np.isfinite(s.curvature_per_mm).sum()) for s in ordered)
            raise DatasetError(
                f"too few samples: the {b.name} block has {b.n_targets} samples with a valid camera radius, "
                f"at least {need[b.name]} are needed ({total} frames, {total_targets} with a valid radius in all); "
                f"record a longer session (at 10 Hz, 5 minutes give about 3000 frames)")
    return split
