"""The training report next to the model: markdown with the held-out errors of both models and two
plots (predicted vs measured curvature over the held-out block; the hysteresis loops there)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from softtwin.statemodel.split import Block, Split


def _plot_heldout(path: Path, block: Block, lstm: list[np.ndarray], ffnn: list[np.ndarray]) -> None:
    # lazy: pulls in matplotlib
    import matplotlib
    matplotlib.use("Agg")
    # lazy: pulls in matplotlib
    import matplotlib.pyplot as plt

    t0 = int(block.pieces[0].t_ns[0])
    fig, ax = plt.subplots(figsize=(11, 4.2), dpi=110)
    for i, (p, yl, yf) in enumerate(zip(block.pieces, lstm, ffnn)):
        t = (p.t_ns - t0) / 1e9
        first = i == 0
        ax.plot(t, p.target * 1e3, ".", ms=3, color="0.55", label="camera (measured)" if first else None)
        if np.isfinite(p.truth).any():
            ax.plot(t, p.truth * 1e3, "-", lw=0.8, color="k", label="truth (emulator)" if first else None)
        ax.plot(t, yl * 1e3, "-", lw=1.3, color="tab:blue", label="LSTM" if first else None)
        ax.plot(t, yf * 1e3, "-", lw=1.0, color="tab:orange", alpha=0.85, label="FFNN (current sample only)"
                if first else None)
    ax.set_xlabel("time in the held-out block (s)")
    ax.set_ylabel("curvature (1/m)")
    ax.set_title("held-out block: predicted vs measured curvature")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_hysteresis(path: Path, split: Split, lstm: list[np.ndarray], ffnn: list[np.ndarray]) -> None:
    """The loops over the whole recording (measured) with the held-out block's predictions on top."""
    # lazy: pulls in matplotlib
    import matplotlib
    matplotlib.use("Agg")
    # lazy: pulls in matplotlib
    import matplotlib.pyplot as plt

    every = [p for b in split.blocks() for p in b.pieces]
    x_all = np.concatenate([p.inputs for p in every])
    y_all = np.concatenate([p.target for p in every])
    test = split.test
    x = np.concatenate([p.inputs for p in test.pieces])
    y = test.cat("target")
    yl, yf = np.concatenate(lstm), np.concatenate(ffnn)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), dpi=110)
    for ax, col, label in ((axes[0], 0, "pressure (bar)"), (axes[1], 1, "strain (V)")):
        ax.plot(x_all[:, col], y_all * 1e3, ".", ms=2, color="0.8", label="camera, whole recording")
        ax.plot(x[:, col], y * 1e3, ".", ms=4, color="k", label="camera, held-out block")
        ax.plot(x[:, col], yl * 1e3, ".", ms=3, color="tab:blue", label="LSTM, held-out")
        ax.plot(x[:, col], yf * 1e3, ".", ms=3, color="tab:orange", label="FFNN, held-out")
        lo, hi = np.percentile(x_all[:, col], [0.5, 99.5])
        pad = 0.05 * (hi - lo)
        ax.set_xlim(lo - pad, hi + pad)  # glitches off the plot: the loop is what is shown
        ax.set_xlabel(label)
        ax.set_ylabel("curvature (1/m)")
        ax.grid(alpha=0.3)
    axes[0].set_title("pressure -> curvature (hysteresis loop)")
    axes[1].set_title("strain -> curvature (loading and unloading branches)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _row(name: str, e: dict) -> str:
    cam, rad, tru = e["camera"], e["radius"], e.get("truth")
    cells = [name, f"{cam['rmse_per_mm'] * 1e3:.3f}", f"{cam['mae_per_mm'] * 1e3:.3f}",
             f"{cam['p95_abs_per_mm'] * 1e3:.3f}",
             f"{tru['rmse_per_mm'] * 1e3:.3f}" if tru and tru.get("n") else "-",
             f"{rad['median_abs_mm']:.2f}" if rad.get("n") else "-",
             f"{rad['median_relative'] * 100:.2f} %" if rad.get("n") else "-"]
    return "| " + " | ".join(cells) + " |"


def write_report(stem: Path, card: dict, split: Split, lstm: list[np.ndarray], ffnn: list[np.ndarray]) -> Path:
    """`<stem>.report.md` with `<stem>.heldout.png` and `<stem>.hysteresis.png`; returns the markdown path."""
    heldout = stem.with_name(stem.name + ".heldout.png")
    loops = stem.with_name(stem.name + ".hysteresis.png")
    _plot_heldout(heldout, split.test, lstm, ffnn)
    _plot_hysteresis(loops, split, lstm, ffnn)
    h = card["held_out"]
    data = card["data"]
    tr = card["training"]
    s = tr["settings"]
    verdict = ("the LSTM beats the feed-forward model" if card["lstm_beats_ffnn"]
               else "the LSTM does NOT beat the feed-forward model")
    lines = [
        f"# State model `{card['model']}`", "",
        f"LSTM ({s['hidden']} hidden, 1 layer) predicting curvature from the history of pressure and strain, "
        f"against a feed-forward baseline ({s['ffnn_hidden']}-{s['ffnn_hidden']} tanh MLP on the current "
        f"sample only) trained on the same split. On the held-out block {verdict} "
        f"(camera RMSE {h['lstm']['camera']['rmse_per_mm'] * 1e3:.3f} vs "
        f"{h['ffnn']['camera']['rmse_per_mm'] * 1e3:.3f} 1/m).", "",
        "## Held-out errors", "",
        "Curvature in 1/m (1/mm x 1000); radius only where the camera fitted a finite radius.", "",
        "| model | RMSE vs camera | MAE vs camera | p95 vs camera | RMSE vs truth | radius median abs (mm) "
        "| radius median rel |",
        "|---|---:|---:|---:|---:|---:|---:|",
        _row("LSTM", h["lstm"]), _row("FFNN", h["ffnn"]), "",
        f"![held-out block]({heldout.name})", "", f"![hysteresis]({loops.name})", "",
        "## Data", "",
        f"Recordings: {', '.join(data['recordings'])}; {data['frames']} frames, {data['with_target']} with a valid "
        f"camera radius; skipped: {data['skipped'] or 'none'}.", "",
        "| block | samples | with target | from (s) | to (s) |", "|---|---:|---:|---:|---:|",
        *[f"| {name} | {b['samples']} | {b['targets']} | {b['start_s']:.1f} | {b['end_s']:.1f} |"
          for name, b in data["split"].items()], "",
        f"Split by time, {data['gap_samples']} samples left out before the validation and the test block.", "",
        "## Training", "",
        f"Epochs {s['epochs']} (best validation at {tr['lstm']['best_epoch']}), window {s['window']} samples "
        f"(truncated BPTT, state carried over {tr['lstm']['lanes']} lanes of {tr['lstm']['lane_length']}), "
        f"seed {s['seed']}, Adam {s['learning_rate']:g} with cosine decay, Huber loss; "
        f"{tr['lstm']['gradient_steps']} LSTM steps in {tr['lstm']['seconds']} s, "
        f"{tr['ffnn']['gradient_steps']} FFNN steps in {tr['ffnn']['seconds']} s; torch {tr['torch']}.", "",
        f"ONNX Runtime, step by step, vs PyTorch over the sequence: max |difference| "
        f"{card['verification']['onnxruntime_vs_torch_max_abs_per_mm']:.2e} 1/mm "
        f"(tolerance {card['verification']['tolerance_per_mm']:g}).", "",
    ]
    path = stem.with_name(stem.name + ".report.md")
    path.write_text("\n".join(lines))
    return path
