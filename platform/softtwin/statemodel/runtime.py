"""The exported state model under ONNX Runtime (no torch): one sample at a time, state kept here.

An LSTM model has inputs `x`, `h`, `c` and outputs `curvature`, `h_out`, `c_out`; a feed-forward
one has `x` -> `curvature` only. `step` feeds one (pressure, strain) sample in raw units and keeps
the state for the next call; `reset` starts again from a zero state.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from softtwin.model.runtime import ModelLoadError
from softtwin.statemodel.export import MODEL_FORMAT


def _options() -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


class StateModelRuntime:
    """A `softtwin train-lstm` model (file path or bytes) ready to step."""

    def __init__(self, model: str | Path | bytes) -> None:
        if isinstance(model, (bytes, bytearray)):
            data, where = bytes(model), "state model"
        else:
            path = Path(model)
            where = str(path)
            if not path.is_file():
                raise ModelLoadError(f"state model {path} not found" if not path.exists() else f"{path} is not a file")
            try:
                data = path.read_bytes()
            except OSError as exc:
                raise ModelLoadError(f"{path}: cannot read ({exc.strerror or exc})") from None
        if not data:
            raise ModelLoadError(f"{where}: empty file, not an ONNX model")
        try:
            self._sess = ort.InferenceSession(data, _options(), providers=["CPUExecutionProvider"])
        except Exception as exc:  # ORT's own pybind exception types
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ModelLoadError(f"{where}: not a valid ONNX model ({msg[:200]})") from None
        self.metadata: dict[str, str] = dict(self._sess.get_modelmeta().custom_metadata_map)
        if self.metadata.get("format") != MODEL_FORMAT:
            raise ModelLoadError(f"{where}: not a softtwin state model (format {self.metadata.get('format')!r}, "
                                 f"expected {MODEL_FORMAT!r}); train one with `softtwin train-lstm`")
        self.kind = self.metadata.get("kind", "")
        inputs = [i.name for i in self._sess.get_inputs()]
        expected = ["x", "h", "c"] if self.kind == "lstm" else ["x"]
        if inputs != expected:
            raise ModelLoadError(f"{where}: a {self.kind or 'state'} model needs inputs {expected}, has {inputs}")
        try:
            self.input_names = tuple(json.loads(self.metadata["input_names"]))
            self.usual_index_step = int(json.loads(self.metadata.get("usual_index_step", "1")))
            self.warmup_steps = int(json.loads(self.metadata.get("warmup_steps", "0")))
        except (KeyError, TypeError, ValueError):
            raise ModelLoadError(f"{where}: unreadable model metadata (input_names)") from None
        shapes = [i.shape for i in self._sess.get_inputs()]
        if any(len(sh) != 2 or not all(isinstance(d, int) for d in sh) for sh in shapes) or shapes[0] != [1, 2] \
                or len(self.input_names) != 2:
            raise ModelLoadError(f"{where}: inputs must be fixed (1, 2) and (1, H) tensors, got {shapes}")
        self.hidden = int(shapes[1][1]) if self.kind == "lstm" else 0
        self._x = np.zeros((1, 2), dtype=np.float32)
        self._h = np.zeros((1, self.hidden), dtype=np.float32)
        self._c = np.zeros((1, self.hidden), dtype=np.float32)
        self._fresh = True

    def reset(self) -> None:
        self._h[:] = 0.0
        self._c[:] = 0.0
        self._fresh = True

    def step(self, x) -> float:
        """One sample (pressure bar, strain V) -> curvature (1/mm); the state moves on."""
        self._x[0] = x
        if self.kind == "lstm":
            if self._fresh:
                self._fresh = False
                for _ in range(self.warmup_steps):
                    _, self._h, self._c = self._sess.run(None, {"x": self._x, "h": self._h, "c": self._c})
            y, self._h, self._c = self._sess.run(None, {"x": self._x, "h": self._h, "c": self._c})
        else:
            (y,) = self._sess.run(None, {"x": self._x})
        return float(y[0, 0])

    def run_sequence(self, inputs: np.ndarray) -> np.ndarray:
        """Curvature over a sequence (N, 2), from a zero state (the state is reset first)."""
        self.reset()
        return np.array([self.step(x) for x in np.asarray(inputs)], dtype=np.float64)
