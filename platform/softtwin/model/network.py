"""The calibration network: a 1-hidden-layer tanh MLP with MATLAB `mapminmax` scaling on both sides.

The forward pass is the published formula of the 2018 network, term for term:

    xp = (x - input.xoffset) * input.gain + input.ymin        # mapminmax to [-1, 1]
    a1 = tanh(b1 + W1 @ xp)                                   # "tansig" == tanh
    a2 = b2 + W2 @ a1                                         # linear output
    y  = (a2 - output.ymin) / output.gain + output.xoffset    # mapminmax reversed
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from softtwin.errors import SofttwinError


class NetworkError(SofttwinError, ValueError):
    """Arrays that do not make a network (wrong shapes, non-finite values, zero gains)."""


def _frozen_array(a, name: str, ndim: int) -> np.ndarray:
    try:
        arr = np.array(a, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise NetworkError(f"{name}: not an array of numbers ({exc})") from None
    if arr.ndim != ndim:
        raise NetworkError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NetworkError(f"{name} contains NaN or infinite values")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class MinMaxScaling:
    """MATLAB `mapminmax` settings: `y = (x - xoffset) * gain + ymin`, one (xoffset, gain) per channel."""

    xoffset: np.ndarray
    gain: np.ndarray
    ymin: float = -1.0

    def __post_init__(self) -> None:
        xo = _frozen_array(self.xoffset, "xoffset", 1)
        g = _frozen_array(self.gain, "gain", 1)
        if xo.shape != g.shape:
            raise NetworkError(f"xoffset {xo.shape} and gain {g.shape} must have the same length")
        if np.any(g == 0):
            raise NetworkError("a mapminmax gain of 0 cannot be reversed")
        if not np.isfinite(self.ymin):
            raise NetworkError("ymin must be finite")
        object.__setattr__(self, "xoffset", xo)
        object.__setattr__(self, "gain", g)
        object.__setattr__(self, "ymin", float(self.ymin))

    @property
    def size(self) -> int:
        return self.xoffset.shape[0]

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Raw -> scaled; `x` is (n,) or (N, n)."""
        return (np.asarray(x, dtype=np.float64) - self.xoffset) * self.gain + self.ymin

    def reverse(self, y: np.ndarray) -> np.ndarray:
        """Scaled -> raw, the inverse of `apply`."""
        return (np.asarray(y, dtype=np.float64) - self.ymin) / self.gain + self.xoffset

    def ranges(self) -> np.ndarray:
        """(n, 2) raw range [xoffset, xoffset + 2/gain] that maps onto [ymin, ymin + 2] ([-1, 1])."""
        return np.stack([self.xoffset, self.xoffset + 2.0 / self.gain], axis=1)

    @classmethod
    def fit(cls, data: np.ndarray) -> "MinMaxScaling":
        """Settings computed on `data` (N, n), columns mapped onto [-1, 1] as MATLAB's mapminmax.

        Constant (or numerically constant) columns cannot be stretched: MATLAB passes them through
        unscaled; here they get gain 1 and are mapped onto the middle of the range, so a constant
        sensor channel feeds exactly 0 into the network and never divides by zero.
        """
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or data.shape[0] < 1:
            raise NetworkError(f"mapminmax needs (N, n) data with N >= 1, got shape {data.shape}")
        if not np.all(np.isfinite(data)):
            raise NetworkError("mapminmax data contains NaN or infinite values")
        ymin, ymax = -1.0, 1.0
        xmin = data.min(axis=0)
        xrange = data.max(axis=0) - xmin
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = (ymax - ymin) / xrange
        fix = ~np.isfinite(gain) | (np.abs(gain) > 1e10) | (xrange == 0)
        gain = np.where(fix, 1.0, gain)
        xoffset = np.where(fix, xmin - 0.5 * (ymax - ymin), xmin)
        return cls(xoffset=xoffset, gain=gain, ymin=ymin)

    def to_dict(self) -> dict:
        return {"xoffset": self.xoffset.tolist(), "gain": self.gain.tolist(), "ymin": self.ymin}


@dataclass(frozen=True, eq=False)
class MlpNetwork:
    """n_in -> hidden (tanh) -> n_out (linear), with input and output mapminmax scaling.

    `w1` is (hidden, n_in), `b1` (hidden,), `w2` (n_out, hidden), `b2` (n_out,), as MATLAB's
    IW{1,1}, b{1}, LW{2,1}, b{2}. Arrays are copied and made read-only on construction.
    """

    input_scaling: MinMaxScaling
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    output_scaling: MinMaxScaling
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    input_units: str = ""
    output_units: str = ""
    name: str = ""
    description: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        w1 = _frozen_array(self.w1, "w1 (IW1_1)", 2)
        b1 = _frozen_array(self.b1, "b1", 1)
        w2 = _frozen_array(self.w2, "w2 (LW2_1)", 2)
        b2 = _frozen_array(self.b2, "b2", 1)
        h, n_in = w1.shape
        n_out = w2.shape[0]
        if h < 1 or n_in < 1 or n_out < 1:
            raise NetworkError(f"empty layer: w1 {w1.shape}, w2 {w2.shape}")
        if b1.shape != (h,):
            raise NetworkError(f"b1 must have {h} entries (one per hidden unit), got {b1.shape[0]}")
        if w2.shape != (n_out, h):
            raise NetworkError(f"w2 must be (n_out, {h}) to follow w1 {w1.shape}, got {w2.shape}")
        if b2.shape != (n_out,):
            raise NetworkError(f"b2 must have {n_out} entries (one per output), got {b2.shape[0]}")
        if not isinstance(self.input_scaling, MinMaxScaling) or not isinstance(self.output_scaling, MinMaxScaling):
            raise NetworkError("input_scaling and output_scaling must be MinMaxScaling")
        if self.input_scaling.size != n_in:
            raise NetworkError(f"input scaling has {self.input_scaling.size} channels, w1 expects {n_in} inputs")
        if self.output_scaling.size != n_out:
            raise NetworkError(f"output scaling has {self.output_scaling.size} channels, w2 gives {n_out} outputs")
        names_in = tuple(str(s) for s in self.input_names)
        names_out = tuple(str(s) for s in self.output_names)
        if names_in and len(names_in) != n_in:
            raise NetworkError(f"{len(names_in)} input names for {n_in} inputs")
        if names_out and len(names_out) != n_out:
            raise NetworkError(f"{len(names_out)} output names for {n_out} outputs")
        for k, v in (("w1", w1), ("b1", b1), ("w2", w2), ("b2", b2),
                     ("input_names", names_in), ("output_names", names_out), ("meta", dict(self.meta))):
            object.__setattr__(self, k, v)

    # ----------------------------------------------------------------- shape
    @property
    def n_in(self) -> int:
        return self.w1.shape[1]

    @property
    def hidden(self) -> int:
        return self.w1.shape[0]

    @property
    def n_out(self) -> int:
        return self.w2.shape[0]

    @property
    def n_params(self) -> int:
        return self.hidden * (self.n_in + 1) + self.n_out * (self.hidden + 1)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n_in, self.hidden, self.n_out)

    # --------------------------------------------------------------- forward
    def forward(self, x: np.ndarray) -> np.ndarray:
        """Outputs for one sample (n_in,) -> (n_out,) or a batch (N, n_in) -> (N, n_out), float64."""
        x = np.asarray(x, dtype=np.float64)
        si, so = self.input_scaling, self.output_scaling
        if x.ndim == 1:
            if x.shape[0] != self.n_in:
                raise NetworkError(f"expected {self.n_in} inputs, got {x.shape[0]}")
            xp = (x - si.xoffset) * si.gain + si.ymin
            a1 = np.tanh(self.b1 + self.w1 @ xp)
            a2 = self.b2 + self.w2 @ a1
            return (a2 - so.ymin) / so.gain + so.xoffset
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise NetworkError(f"expected inputs of shape (N, {self.n_in}), got {x.shape}")
        xp = (x - si.xoffset) * si.gain + si.ymin
        a1 = np.tanh(xp @ self.w1.T + self.b1)
        a2 = a1 @ self.w2.T + self.b2
        return (a2 - so.ymin) / so.gain + so.xoffset

    __call__ = forward

    def with_names(self, **changes) -> "MlpNetwork":
        """A copy with some descriptive fields changed (names, units, name, description, meta)."""
        allowed = {"input_names", "output_names", "input_units", "output_units", "name", "description", "meta"}
        bad = set(changes) - allowed
        if bad:
            raise TypeError(f"with_names() cannot change {', '.join(sorted(bad))}")
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """The 2018 JSON layout (input/output mapminmax, b1, IW1_1, b2, LW2_1), plus names and units."""
        return {"name": self.name, "description": self.description,
                "input_names": list(self.input_names), "output_names": list(self.output_names),
                "input_units": self.input_units, "output_units": self.output_units,
                "input": self.input_scaling.to_dict(), "b1": self.b1.tolist(), "IW1_1": self.w1.tolist(),
                "b2": self.b2.tolist(), "LW2_1": self.w2.tolist(), "output": self.output_scaling.to_dict()}

    def equal_weights(self, other: "MlpNetwork") -> bool:
        """Bit-identical weights and scalings (names ignored)."""
        pairs = ((self.w1, other.w1), (self.b1, other.b1), (self.w2, other.w2), (self.b2, other.b2),
                 (self.input_scaling.xoffset, other.input_scaling.xoffset),
                 (self.input_scaling.gain, other.input_scaling.gain),
                 (self.output_scaling.xoffset, other.output_scaling.xoffset),
                 (self.output_scaling.gain, other.output_scaling.gain))
        return (all(a.shape == b.shape and np.array_equal(a, b) for a, b in pairs)
                and self.input_scaling.ymin == other.input_scaling.ymin
                and self.output_scaling.ymin == other.output_scaling.ymin)
