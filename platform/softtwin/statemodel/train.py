"""Training (PyTorch, the optional `train` extra): an LSTM and a feed-forward baseline on one split.

The LSTM is trained with truncated back-propagation through time, statefully: the training block
is cut into a few long lanes that run side by side in one batch, each from a zero state (as the
live stage starts); a lane is fed `window` samples at a time and its state is carried, detached,
to the next window, so the model learns to keep a state over the whole history while gradients
flow over `window` samples only. Window boundaries move by a random offset every epoch.

The baseline (MLP on the current pressure and strain only) gets the same number of gradient
steps, on all training samples at once. Both minimise a Huber loss on the normalised curvature
(camera outliers weigh linearly, not squared) and keep the weights of their best validation epoch.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from tqdm import tqdm

from softtwin.errors import ConfigError, SofttwinError
from softtwin.statemodel.split import Block, Normaliser, Split

TORCH_HINT = "pip install 'softtwin[train]' (or: pip install torch==2.13.0)"


class TrainError(SofttwinError, RuntimeError):
    """Training that cannot run (no PyTorch, bad settings), said for a person."""


def import_torch():
    """torch, or a TrainError that says how to install it."""
    try:
        # lazy: pulls in torch
        import torch
    except ImportError:
        raise TrainError(f"training needs PyTorch, which is not installed: {TORCH_HINT}") from None
    return torch


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 150
    hidden: int = 32
    window: int = 50
    seed: int = 0
    lanes: int = 4
    learning_rate: float = 1e-2
    ffnn_hidden: int = 32
    huber_delta: float = 1.0
    grad_clip: float = 1.0
    warmup: int = 20
    """Samples of warm-up on the first input of a lane or a piece before its first output (the
    runtime does the same after each reset); their outputs are not trained on."""
    threads: int = 1
    """Small models on a shared 2-core machine: one thread is fastest and disturbs least."""

    def __post_init__(self) -> None:
        if not 1 <= self.epochs <= 100_000:
            raise ConfigError("--epochs must be in [1, 100000]")
        if not 1 <= self.hidden <= 1024:
            raise ConfigError("--hidden must be in [1, 1024]")
        if not 2 <= self.window <= 10_000:
            raise ConfigError("--window must be in [2, 10000]")
        if not 1 <= self.lanes <= 1024:
            raise ConfigError("lanes must be in [1, 1024]")
        if not (self.learning_rate > 0 and self.huber_delta > 0 and self.grad_clip > 0):
            raise ConfigError("learning rate, Huber delta and gradient clip must be positive")
        if not 0 <= self.warmup <= 1000:
            raise ConfigError("warmup must be in [0, 1000]")
        if not 1 <= self.ffnn_hidden <= 1024 or self.threads < 1:
            raise ConfigError("ffnn_hidden must be in [1, 1024] and threads >= 1")


@dataclass
class TrainResult:
    lstm: object
    ffnn: object
    normaliser: Normaliser
    config: TrainConfig
    history: dict = field(default_factory=dict)


def _modules(torch):
    nn = torch.nn

    class LstmNet(nn.Module):
        """(B, T, 2) normalised inputs -> (B, T) normalised curvature; state (h, c) in and out.

        The head sees the current input beside the LSTM's output (a skip connection): the nearly
        linear strain -> curvature map is then a direct path that extrapolates like the baseline,
        and the recurrent part only has to learn what memory adds (the hysteresis branch)."""

        def __init__(self, hidden: int) -> None:
            super().__init__()
            self.lstm = nn.LSTM(2, hidden, batch_first=True)
            self.head = nn.Linear(hidden + 2, 1)

        def forward(self, x, state=None):
            y, state = self.lstm(x, state)
            return self.head(torch.cat([y, x], dim=-1)).squeeze(-1), state

    class MlpNet(nn.Module):
        """(N, 2) normalised current inputs -> (N,) normalised curvature."""

        def __init__(self, hidden: int) -> None:
            super().__init__()
            self.net = nn.Sequential(nn.Linear(2, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                     nn.Linear(hidden, 1))

        def forward(self, x):
            return self.net(x).squeeze(-1)

    return LstmNet, MlpNet


def _lanes(block: Block, norm: Normaliser, config: TrainConfig):
    """Cut the training pieces into about `config.lanes` lanes: X (L, T, 2), Y (L, T), mask (L, T)."""
    total = block.n_samples
    lane_len = max(4 * config.window, math.ceil(total / config.lanes))
    xs, ys = [], []
    for p in block.pieces:
        x, y = norm.inputs(p.inputs), norm.target(p.target)
        n_lanes = max(1, round(len(p) / lane_len))
        for part in np.array_split(np.arange(len(p)), n_lanes):
            if len(part) >= 2:
                xs.append(np.concatenate([np.repeat(x[part[:1]], config.warmup, axis=0), x[part]]))
                ys.append(np.concatenate([np.full(config.warmup, np.nan), y[part]]))
    t_max = max(len(x) for x in xs)
    X = np.zeros((len(xs), t_max, 2), dtype=np.float32)
    Y = np.zeros((len(xs), t_max), dtype=np.float32)
    M = np.zeros((len(xs), t_max), dtype=bool)
    for i, (x, y) in enumerate(zip(xs, ys)):
        X[i, :len(x)] = x
        ok = np.isfinite(y)
        Y[i, :len(y)] = np.where(ok, y, 0.0)
        M[i, :len(y)] = ok
    return X, Y, M


def predict_lstm(torch, net, block: Block, norm: Normaliser, warmup: int) -> list[np.ndarray]:
    """Curvature (1/mm) over each piece of a block, each from a warmed-up zero state."""
    out = []
    with torch.no_grad():
        for p in block.pieces:
            x = norm.inputs(p.inputs)
            x = np.concatenate([np.repeat(x[:1], warmup, axis=0), x]).astype(np.float32)
            y, _ = net(torch.from_numpy(x)[None])
            out.append(y[0, warmup:].numpy().astype(np.float64) * norm.target_std + norm.target_mean)
    return out


def predict_ffnn(torch, net, block: Block, norm: Normaliser) -> list[np.ndarray]:
    out = []
    with torch.no_grad():
        for p in block.pieces:
            y = net(torch.from_numpy(norm.inputs(p.inputs).astype(np.float32)))
            out.append(y.numpy().astype(np.float64) * norm.target_std + norm.target_mean)
    return out


def _val_rmse(pred: list[np.ndarray], block: Block, norm: Normaliser) -> float:
    p, y = np.concatenate(pred), block.cat("target")
    ok = np.isfinite(y)
    return float(np.sqrt(np.mean(((p[ok] - y[ok]) / norm.target_std) ** 2)))


def _huber(torch, pred, target, mask, delta: float):
    return torch.nn.functional.huber_loss(pred[mask], target[mask], delta=delta)


def train_lstm(torch, split: Split, norm: Normaliser, config: TrainConfig, bar=None):
    """Stateful truncated BPTT over lanes; returns (net, history)."""
    LstmNet, _ = _modules(torch)
    net = LstmNet(config.hidden)
    X, Y, M = (torch.from_numpy(a) for a in _lanes(split.train, norm, config))
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs, eta_min=config.learning_rate / 10)
    rng = np.random.default_rng(config.seed)
    t_len = X.shape[1]
    best = (math.inf, -1, None)
    curve, steps = [], 0
    for epoch in range(config.epochs):
        net.train()
        offset = int(rng.integers(1, config.window + 1))
        edges = [0] + list(range(offset, t_len, config.window)) + [t_len]
        state = None
        for a, b in zip(edges[:-1], edges[1:]):
            if b <= a:
                continue
            y, state = net(X[:, a:b], state)
            state = tuple(s.detach() for s in state)
            m = M[:, a:b]
            if not bool(m.any()):
                continue
            loss = _huber(torch, y, Y[:, a:b], m, config.huber_delta)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), config.grad_clip)
            opt.step()
            steps += 1
        sched.step()
        net.eval()
        val = _val_rmse(predict_lstm(torch, net, split.validation, norm, config.warmup), split.validation, norm)
        curve.append(val)
        if val < best[0]:
            best = (val, epoch, {k: v.clone() for k, v in net.state_dict().items()})
        if bar is not None:
            bar.update(1)
            bar.set_postfix(lstm_val=f"{val:.3f}", best=f"{best[0]:.3f}")
    net.load_state_dict(best[2])
    net.eval()
    return net, {"best_epoch": best[1] + 1, "best_validation_rmse_norm": best[0], "validation_curve": curve,
                 "gradient_steps": steps, "lanes": int(X.shape[0]), "lane_length": int(t_len)}


def train_ffnn(torch, split: Split, norm: Normaliser, config: TrainConfig, steps: int, bar=None):
    """Full-batch Adam on all training samples with a target; best validation weights kept."""
    _, MlpNet = _modules(torch)
    net = MlpNet(config.ffnn_hidden)
    x = norm.inputs(np.concatenate([p.inputs for p in split.train.pieces]))
    y = norm.target(split.train.cat("target"))
    ok = np.isfinite(y)
    X = torch.from_numpy(x[ok].astype(np.float32))
    Y = torch.from_numpy(y[ok].astype(np.float32))
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=config.learning_rate / 10)
    every = max(1, steps // config.epochs)
    best = (math.inf, -1, None)
    for step in range(steps):
        net.train()
        loss = torch.nn.functional.huber_loss(net(X), Y, delta=config.huber_delta)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), config.grad_clip)
        opt.step()
        sched.step()
        if (step + 1) % every == 0 or step == steps - 1:
            net.eval()
            val = _val_rmse(predict_ffnn(torch, net, split.validation, norm), split.validation, norm)
            if val < best[0]:
                best = (val, step, {k: v.clone() for k, v in net.state_dict().items()})
            if bar is not None:
                bar.update(1)
                bar.set_postfix(ffnn_val=f"{val:.3f}", best=f"{best[0]:.3f}")
    net.load_state_dict(best[2])
    net.eval()
    return net, {"best_step": best[1] + 1, "best_validation_rmse_norm": best[0], "gradient_steps": steps}


def train_models(split: Split, config: TrainConfig, progress: bool = False) -> TrainResult:
    """Fit both models on one split (normalisation from its training block)."""
    torch = import_torch()

    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    norm = Normaliser.fit(split.train)
    t0 = time.perf_counter()
    with tqdm(total=config.epochs, desc="train-lstm: LSTM", unit="epoch", disable=not progress,
              mininterval=0.5, leave=False) as bar:
        lstm, lstm_hist = train_lstm(torch, split, norm, config, bar)
    t1 = time.perf_counter()
    steps = max(300, lstm_hist["gradient_steps"])
    with tqdm(total=config.epochs, desc="train-lstm: FFNN", unit="check", disable=not progress,
              mininterval=0.5, leave=False) as bar:
        ffnn, ffnn_hist = train_ffnn(torch, split, norm, config, steps, bar)
    t2 = time.perf_counter()
    lstm_hist["seconds"] = round(t1 - t0, 2)
    ffnn_hist["seconds"] = round(t2 - t1, 2)
    return TrainResult(lstm, ffnn, norm, config,
                       {"lstm": lstm_hist, "ffnn": ffnn_hist, "settings": asdict(config),
                        "torch": torch.__version__})
