"""Calibration datasets: sensor inputs with ground-truth targets, one `.npz` file.

Keys: `inputs` (N, n_in) float64 raw sensor values; `targets` (N, n_out)
float64 marker coordinates in mm, marker-major (m0.x, m0.y, m1.x, ...);
`input_names`, `target_names`; optional `pose_targets` (N, n_pose) with
`pose_names` (the free pose parameters, for the end-to-end network) and
`contact` (N,) bool (an obstacle stopped the actuator); optional `configuration`
(N,) int (the configuration a row was recorded in: rows of one configuration
are correlated, a split never cuts one) and `session` (N,) int (index into
`meta["sources"]`); `meta` a JSON string (profile, seed, generator, labels,
provenance). The hash covers the arrays, so a model card can name exactly the
data it was trained on.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from softtwin.errors import SofttwinError


class DatasetError(SofttwinError, ValueError):
    """A dataset file that is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class Dataset:
    inputs: np.ndarray
    targets: np.ndarray
    input_names: tuple[str, ...]
    target_names: tuple[str, ...]
    pose_targets: np.ndarray | None = None
    pose_names: tuple[str, ...] = ()
    contact: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    configuration: np.ndarray | None = None
    session: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.inputs.shape[0] if self.inputs.ndim == 2 else -1
        if n < 1 or self.targets.ndim != 2 or self.targets.shape[0] != n:
            raise DatasetError(f"inputs {self.inputs.shape} and targets {self.targets.shape} "
                               "must be (N, k) with the same N")
        if len(self.input_names) != self.inputs.shape[1] or len(self.target_names) != self.targets.shape[1]:
            raise DatasetError("one name per input and per target column is required")
        if self.pose_targets is not None and (self.pose_targets.shape[0] != n
                                              or len(self.pose_names) != self.pose_targets.shape[1]):
            raise DatasetError("pose_targets must be (N, len(pose_names))")
        if self.contact is not None and self.contact.shape != (n,):
            raise DatasetError("contact must be (N,)")
        for name in ("configuration", "session"):
            a = getattr(self, name)
            if a is not None and a.shape != (n,):
                raise DatasetError(f"{name} must be (N,)")
        for name in ("inputs", "targets", "pose_targets"):
            a = getattr(self, name)
            if a is not None and not np.all(np.isfinite(a)):
                raise DatasetError(f"{name} contains NaN or infinite values")

    def __len__(self) -> int:
        return self.inputs.shape[0]

    def sha256(self) -> str:
        h = hashlib.sha256()
        for a in (self.inputs, self.targets, self.pose_targets):
            if a is not None:
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        h.update(json.dumps([self.input_names, self.target_names, self.pose_names]).encode())
        return h.hexdigest()


def save_dataset(path: Path, ds: Dataset) -> None:
    arrays = {"inputs": ds.inputs.astype(np.float64), "targets": ds.targets.astype(np.float64),
              "input_names": np.array(ds.input_names), "target_names": np.array(ds.target_names),
              "meta": np.array(json.dumps(ds.meta))}
    if ds.pose_targets is not None:
        arrays["pose_targets"] = ds.pose_targets.astype(np.float64)
        arrays["pose_names"] = np.array(ds.pose_names)
    if ds.contact is not None:
        arrays["contact"] = ds.contact.astype(bool)
    for name in ("configuration", "session"):
        if getattr(ds, name) is not None:
            arrays[name] = getattr(ds, name).astype(np.int64)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def load_dataset(path: Path) -> Dataset:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            missing = {"inputs", "targets", "input_names", "target_names"} - files
            if missing:
                raise DatasetError(f"{path}: not a softtwin dataset (missing {', '.join(sorted(missing))})")
            return Dataset(
                inputs=np.asarray(z["inputs"], dtype=np.float64), targets=np.asarray(z["targets"], dtype=np.float64),
                input_names=tuple(str(s) for s in z["input_names"]),
                target_names=tuple(str(s) for s in z["target_names"]),
                pose_targets=np.asarray(z["pose_targets"], dtype=np.float64) if "pose_targets" in files else None,
                pose_names=tuple(str(s) for s in z["pose_names"]) if "pose_names" in files else (),
                contact=np.asarray(z["contact"], dtype=bool) if "contact" in files else None,
                meta=json.loads(str(z["meta"])) if "meta" in files else {},
                configuration=np.asarray(z["configuration"], dtype=np.int64) if "configuration" in files else None,
                session=np.asarray(z["session"], dtype=np.int64) if "session" in files else None)
    except FileNotFoundError:
        raise DatasetError(f"dataset {path} not found") from None
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        if isinstance(exc, DatasetError):
            raise
        raise DatasetError(f"{path}: not a readable dataset ({exc})") from None
