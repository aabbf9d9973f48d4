"""Levenberg-Marquardt with Bayesian regularisation, as MATLAB's `trainbr` (Foresee & Hagan 1997).

Objective F(w) = beta * E_D + alpha * E_W with E_D the sum of squared errors (targets scaled to
[-1, 1]) and E_W the sum of squared weights and biases. Each epoch:

1. LM step on F with the Gauss-Newton Hessian: dw = -(beta J'J + (mu + alpha) I)^-1 (beta J'r + alpha w);
   accepted if F decreases (then mu *= mu_dec), otherwise mu *= mu_inc and retried, up to mu_max.
2. MacKay's evidence update at the new point: gamma = P - alpha * tr((beta J'J + alpha I)^-1)
   (the effective number of parameters, 0 <= gamma <= P), alpha = gamma / (2 E_W),
   beta = (n - gamma) / (2 E_D) with n the number of error terms.

Stops on max epochs, mu > mu_max, or |grad F| < min_grad (grad F = 2 (beta J'r + alpha w)).
There is no validation stop (trainbr disables it). Parameters and normal-equation entries below
1e-150 in magnitude are flushed to 0 (denormals would make LAPACK ~6x slower; see `_flush_tiny`).
Initialisation: Nguyen-Widrow for the tanh
layer (MATLAB `initnw`: inputs and net inputs in [-1, 1] and the tanh active range [-2, 2]),
uniform [-1, 1] for the linear output layer.

Parameter vector layout (not MATLAB's getwb order): [W1 | b1] row by row (hidden x (n_in + 1)),
then [W2 | b2] row by row (n_out x (hidden + 1)). Residuals r = y - t, sample-major (n, k).

Speed: the Jacobian of a 1-hidden-layer network has structure, so J'J is assembled from
Z'Z (Z[n, (j, i)] = (1 - a1[n, j]^2) * [xp, 1][n, i]), W2'W2 and A'A (A = [a1, 1]) without ever
forming J: O(N (h (n_in+1))^2) instead of O(N n_out P^2) per epoch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
import scipy.linalg

from softtwin.errors import SofttwinError
from softtwin.model._blas import limit_blas_threads
from softtwin.model.network import MinMaxScaling, MlpNetwork


class TrainingError(SofttwinError, ValueError):
    """Training data that cannot be trained on (shapes, NaN, too few samples)."""


class Dims(NamedTuple):
    n_in: int
    hidden: int
    n_out: int

    @property
    def n_hidden_params(self) -> int:
        return self.hidden * (self.n_in + 1)

    @property
    def n_params(self) -> int:
        return self.n_hidden_params + self.n_out * (self.hidden + 1)


@dataclass(frozen=True)
class TrainbrConfig:
    hidden: int = 10
    epochs: int = 1000
    mu: float = 0.005
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-7
    seed: int = 0
    max_time_s: float | None = None

    def __post_init__(self) -> None:
        if self.hidden < 1:
            raise TrainingError("hidden must be >= 1")
        if self.epochs < 0:
            raise TrainingError("epochs must be >= 0")
        if not (0 < self.mu_dec < 1 < self.mu_inc) or self.mu <= 0 or self.mu_max <= self.mu:
            raise TrainingError("need mu > 0, 0 < mu_dec < 1 < mu_inc and mu_max > mu")


@dataclass(frozen=True)
class EpochInfo:
    """Progress of one epoch (sse and mse in the scaled [-1, 1] target space)."""

    epoch: int
    epochs: int
    sse: float
    mse: float
    ssw: float
    perf: float
    gamma: float
    alpha: float
    beta: float
    mu: float
    grad: float


@dataclass(frozen=True)
class TrainResult:
    network: MlpNetwork
    params: np.ndarray
    epochs: int
    stop_reason: str
    gamma: float
    alpha: float
    beta: float
    n_params: int
    n_errors: int
    sse: float
    mse: float
    seconds: float
    seed: int
    history: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {"epochs": self.epochs, "stop_reason": self.stop_reason, "gamma": self.gamma,
                "alpha": self.alpha, "beta": self.beta, "n_params": self.n_params, "n_errors": self.n_errors,
                "train_sse_scaled": self.sse, "train_mse_scaled": self.mse, "seconds": self.seconds,
                "seed": self.seed}


# ------------------------------------------------------------------ the network in the scaled space
def pack(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    return np.concatenate([np.column_stack([w1, b1]).ravel(), np.column_stack([w2, b2]).ravel()])


def unpack(params: np.ndarray, dims: Dims) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n_in, h, n_out = dims
    if params.shape != (dims.n_params,):
        raise ValueError(f"expected {dims.n_params} parameters for {n_in}-{h}-{n_out}, got {params.shape}")
    hid = params[:dims.n_hidden_params].reshape(h, n_in + 1)
    out = params[dims.n_hidden_params:].reshape(n_out, h + 1)
    return hid[:, :n_in], hid[:, n_in], out[:, :h], out[:, h]


def forward_scaled(params: np.ndarray, xp: np.ndarray, dims: Dims) -> tuple[np.ndarray, np.ndarray]:
    """(outputs (N, n_out), hidden activations (N, hidden)) in the scaled space."""
    w1, b1, w2, b2 = unpack(params, dims)
    a1 = np.tanh(xp @ w1.T + b1)
    return a1 @ w2.T + b2, a1


def jacobian(params: np.ndarray, xp: np.ndarray, dims: Dims) -> np.ndarray:
    """The full Jacobian dy/dw, (N * n_out, P), rows sample-major (n, k); for tests and small problems."""
    n_in, h, n_out = dims
    n = xp.shape[0]
    _, _, w2, _ = unpack(params, dims)
    _, a1 = forward_scaled(params, xp, dims)
    xt = np.column_stack([xp, np.ones(n)])
    z3 = (1.0 - a1 * a1)[:, :, None] * xt[:, None, :]                       # (N, h, n_in+1)
    j_hidden = w2[None, :, :, None] * z3[:, None, :, :]                      # (N, n_out, h, n_in+1)
    at = np.column_stack([a1, np.ones(n)])
    j_out = np.eye(n_out)[None, :, :, None] * at[:, None, None, :]           # (N, n_out, n_out, h+1)
    return np.concatenate([j_hidden.reshape(n * n_out, -1), j_out.reshape(n * n_out, -1)], axis=1)


def normal_equations(params: np.ndarray, xp: np.ndarray, tp: np.ndarray, dims: Dims
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    """(J'J (P, P), J'r (P,), sse) at `params`, with r = y - t, assembled from the block structure."""
    n_in, h, n_out = dims
    n = xp.shape[0]
    w1, b1, w2, b2 = unpack(params, dims)
    a1 = np.tanh(xp @ w1.T + b1)
    r = a1 @ w2.T + b2 - tp
    d = 1.0 - a1 * a1
    xt = np.empty((n, n_in + 1))
    xt[:, :n_in] = xp
    xt[:, n_in] = 1.0
    at = np.empty((n, h + 1))
    at[:, :h] = a1
    at[:, h] = 1.0
    z = (d[:, :, None] * xt[:, None, :]).reshape(n, -1)                     # (N, h*(n_in+1))
    ph, po = dims.n_hidden_params, n_out * (h + 1)
    jj = np.empty((ph + po, ph + po))
    g = w2.T @ w2
    jj[:ph, :ph] = (z.T @ z) * np.kron(g, np.ones((n_in + 1, n_in + 1)))
    aa = at.T @ at
    jj[ph:, ph:] = np.kron(np.eye(n_out), aa)
    za = (z.T @ at).reshape(h, n_in + 1, h + 1)
    cross = np.einsum("kj,jil->jikl", w2, za).reshape(ph, po)
    jj[:ph, ph:] = cross
    jj[ph:, :ph] = cross.T
    jr_hidden = ((d * (r @ w2)).T @ xt).ravel()                              # (h, n_in+1)
    jr_out = (r.T @ at).ravel()                                              # (n_out, h+1)
    jr = np.concatenate([jr_hidden, jr_out])
    _flush_tiny(jj)
    _flush_tiny(jr)
    return jj, jr, float(np.einsum("ij,ij->", r, r))


_TINY = 1e-150


def _flush_tiny(a: np.ndarray) -> np.ndarray:
    """Zero entries below 1e-150 in magnitude, in place.

    Weights that only the regulariser acts on (e.g. the output row of a constant target, whose
    optimum is exactly 0) shrink geometrically every epoch and reach denormal numbers after a few
    hundred epochs; LAPACK on denormals is ~6x slower (measured: 5.5 -> 33 ms per epoch). Values
    this small contribute nothing representable to any sum here.
    """
    a[np.abs(a) < _TINY] = 0.0
    return a


def _sse(params: np.ndarray, xp: np.ndarray, tp: np.ndarray, dims: Dims) -> float:
    y, _ = forward_scaled(params, xp, dims)
    r = y - tp
    return float(np.einsum("ij,ij->", r, r))


def nguyen_widrow(dims: Dims, rng: np.random.Generator) -> np.ndarray:
    """Initial parameters: MATLAB initnw for the tanh layer (inputs in [-1, 1]), rands for the output."""
    n_in, h, n_out = dims
    w_mag = 0.7 * h ** (1.0 / n_in)
    w_dir = rng.standard_normal((h, n_in))
    w_dir /= np.linalg.norm(w_dir, axis=1, keepdims=True)
    w1 = w_mag * w_dir
    b1 = np.zeros(h) if h == 1 else w_mag * np.linspace(-1.0, 1.0, h) * np.sign(w1[:, 0])
    w1, b1 = 2.0 * w1, 2.0 * b1                   # tanh active range [-2, 2] (MATLAB tansig.activeInputRange)
    w2 = rng.uniform(-1.0, 1.0, (n_out, h))
    b2 = rng.uniform(-1.0, 1.0, n_out)
    return pack(w1, b1, w2, b2)


# ------------------------------------------------------------------ training
def trainbr_scaled(xp: np.ndarray, tp: np.ndarray, config: TrainbrConfig = TrainbrConfig(), *,
                   params0: np.ndarray | None = None,
                   progress: Callable[[EpochInfo], bool | None] | None = None) -> tuple[np.ndarray, dict]:
    """Train on data already in the scaled space; returns (params, info). `progress` may return True to stop.

    Runs with one BLAS thread (see softtwin.model._blas): faster here, and the result does not depend
    on the machine's core count.
    """
    with limit_blas_threads(1):
        return _trainbr_scaled(xp, tp, config, params0, progress)


def _trainbr_scaled(xp, tp, config, params0, progress):
    xp = np.ascontiguousarray(xp, dtype=np.float64)
    tp = np.ascontiguousarray(tp, dtype=np.float64)
    dims = Dims(xp.shape[1], config.hidden, tp.shape[1])
    p = dims.n_params
    n_err = tp.size
    w = nguyen_widrow(dims, np.random.default_rng(config.seed)) if params0 is None else np.array(params0, float)
    eye = np.eye(p)
    t0 = time.perf_counter()

    jj, jr, sse = normal_equations(w, xp, tp, dims)
    ssw = float(w @ w)
    gamma = float(p)
    beta = 1.0 if sse == 0 else (n_err - gamma) / (2.0 * sse)
    if beta <= 0:
        beta = 1.0
    alpha = gamma / (2.0 * ssw) if ssw > 0 else 1.0
    perf = beta * sse + alpha * ssw
    mu = config.mu
    grad = 2.0 * float(np.linalg.norm(beta * jr + alpha * w))
    hist = {k: [] for k in ("sse", "ssw", "perf", "gamma", "alpha", "beta", "mu", "grad")}
    stop = "epochs"
    epoch = 0
    for epoch in range(config.epochs + 1):
        for k, v in (("sse", sse), ("ssw", ssw), ("perf", perf), ("gamma", gamma), ("alpha", alpha),
                     ("beta", beta), ("mu", mu), ("grad", grad)):
            hist[k].append(v)
        if progress is not None and epoch > 0:
            if progress(EpochInfo(epoch, config.epochs, sse, sse / n_err, ssw, perf, gamma, alpha, beta, mu, grad)):
                stop = "stopped"
                break
        if mu > config.mu_max:
            stop = "mu_max"
            break
        if grad < config.min_grad:
            stop = "min_grad"
            break
        if epoch == config.epochs:
            stop = "epochs"
            break
        if config.max_time_s is not None and time.perf_counter() - t0 > config.max_time_s:
            stop = "time"
            break
        # Levenberg-Marquardt: raise mu until the regularised objective decreases
        rhs = beta * jr + alpha * w
        h_data = beta * jj
        while mu <= config.mu_max:
            try:
                cf = scipy.linalg.cho_factor(h_data + (mu + alpha) * eye, lower=True, check_finite=False)
                dw = -scipy.linalg.cho_solve(cf, rhs, check_finite=False)
            except (np.linalg.LinAlgError, ValueError):
                mu *= config.mu_inc
                continue
            w_new = w + dw
            sse_new = _sse(w_new, xp, tp, dims)
            ssw_new = float(w_new @ w_new)
            perf_new = beta * sse_new + alpha * ssw_new
            if perf_new < perf and np.isfinite(perf_new):
                w = _flush_tiny(w_new)
                mu = max(mu * config.mu_dec, 1e-20)
                break
            mu *= config.mu_inc
        if mu > config.mu_max:
            continue  # stop reported at the top of the next epoch, weights of the last accepted step
        # evidence framework at the new point
        jj, jr, sse = normal_equations(w, xp, tp, dims)
        ssw = float(w @ w)
        try:
            cf = scipy.linalg.cho_factor(beta * jj + alpha * eye, lower=True, check_finite=False)
            linv = scipy.linalg.solve_triangular(cf[0], eye, lower=True, check_finite=False)
            trace_inv = float(np.einsum("ij,ij->", linv, linv))
            gamma = float(min(max(p - alpha * trace_inv, 0.0), p))
        except (np.linalg.LinAlgError, ValueError):
            pass  # keep the previous gamma
        if ssw > 0:
            alpha = gamma / (2.0 * ssw)
        if sse > 0 and n_err > gamma:
            beta = (n_err - gamma) / (2.0 * sse)
        perf = beta * sse + alpha * ssw
        grad = 2.0 * float(np.linalg.norm(beta * jr + alpha * w))
    info = {"epochs": epoch, "stop_reason": stop, "gamma": gamma, "alpha": alpha, "beta": beta, "mu": mu,
            "sse": sse, "ssw": ssw, "n_params": p, "n_errors": n_err, "seconds": time.perf_counter() - t0,
            "history": {k: np.asarray(v) for k, v in hist.items()}}
    return w, info


def check_training_data(inputs, targets) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(inputs, dtype=np.float64)
    t = np.asarray(targets, dtype=np.float64)
    if x.ndim != 2 or t.ndim != 2 or x.shape[0] != t.shape[0]:
        raise TrainingError(f"inputs {x.shape} and targets {t.shape} must be (N, n_in) and (N, n_out)")
    if x.shape[0] < 2:
        raise TrainingError("at least 2 training samples are needed")
    if not np.all(np.isfinite(x)):
        raise TrainingError("training inputs contain NaN or infinite values")
    if not np.all(np.isfinite(t)):
        raise TrainingError("training targets contain NaN or infinite values")
    return x, t


def trainbr(inputs, targets, config: TrainbrConfig = TrainbrConfig(), *,
            progress: Callable[[EpochInfo], bool | None] | None = None,
            input_names=(), output_names=(), input_units: str = "", output_units: str = "",
            name: str = "") -> TrainResult:
    """Train an n_in-hidden-n_out tanh network on raw data; scalings are mapminmax of this data."""
    x, t = check_training_data(inputs, targets)
    sx, st = MinMaxScaling.fit(x), MinMaxScaling.fit(t)
    params, info = trainbr_scaled(sx.apply(x), st.apply(t), config, progress=progress)
    dims = Dims(x.shape[1], config.hidden, t.shape[1])
    w1, b1, w2, b2 = unpack(params, dims)
    net = MlpNetwork(input_scaling=sx, w1=w1, b1=b1, w2=w2, b2=b2, output_scaling=st,
                     input_names=tuple(input_names), output_names=tuple(output_names),
                     input_units=input_units, output_units=output_units, name=name,
                     description=f"{dims.n_in}-{dims.hidden}-{dims.n_out} tanh MLP, trainbr (LM + Bayesian "
                                 "regularisation), mapminmax scaling")
    params.setflags(write=False)
    return TrainResult(network=net, params=params, epochs=info["epochs"], stop_reason=info["stop_reason"],
                       gamma=info["gamma"], alpha=info["alpha"], beta=info["beta"], n_params=info["n_params"],
                       n_errors=info["n_errors"], sse=info["sse"], mse=info["sse"] / info["n_errors"],
                       seconds=info["seconds"], seed=config.seed, history=info["history"])
