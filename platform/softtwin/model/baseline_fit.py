"""What the baselines share: inputs standardised on the training part, one setting chosen on validation."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def standardisation(x_train: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, scale) of the training inputs; a constant input keeps scale 1 instead of dividing by zero."""
    mean = x_train.mean(axis=0)
    scale = x_train.std(axis=0)
    return mean, np.where(scale > 1e-12, scale, 1.0)


def best_on(models: Iterable, x: np.ndarray, y: np.ndarray, held: np.ndarray):
    """The model with the lowest mean squared error on the rows `held`."""
    best = None
    for model in models:
        err = float(np.mean((model.predict(x[held]) - y[held]) ** 2))
        if best is None or err < best[0]:
            best = (err, model)
    return best[1]
