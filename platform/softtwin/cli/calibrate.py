"""`softtwin calibrate` and `softtwin import-matlab`: the command-line adapters of `softtwin.model.calibrate`."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from tqdm import tqdm

from softtwin.errors import ConfigError
from softtwin.model.calibrate import (
    CARD_FORMAT,
    CalibrationConfig,
    CalibrationError,
    CalibrationResult,
    calibrate,
    calibrate_baseline,
    card_path_for,
    json_default,
    software_versions,
    write_baseline,
    write_json,
    write_model,
)
from softtwin.model.dataset import DatasetError, load_dataset
from softtwin.model.network import MlpNetwork, NetworkError
from softtwin.model.trainbr import EpochInfo, TrainbrConfig, TrainingError


def _fail(message: str) -> int:
    print(f"softtwin: error: {message}", file=sys.stderr)
    return 2


def add_calibrate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET", help="calibration dataset (.npz, softtwin.model.dataset format)")
    p.add_argument("-o", "--output", default="model.onnx", help="ONNX model to write; the card goes beside it "
                   "(model.onnx -> model.card.json) [model.onnx]")
    p.add_argument("--hidden", type=int, default=10, help="hidden tanh units [10]")
    p.add_argument("--seed", type=int, default=0, help="seed of the split and the initialisations [0]")
    p.add_argument("--epochs", type=int, default=1000, help="maximum trainbr epochs per restart [1000]")
    p.add_argument("--restarts", type=int, default=3, help="initialisations; the best on validation is kept [3]")
    p.add_argument("--end-to-end", action="store_true",
                   help="train the holistic variant: sensor counts straight to the free pose parameters")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="ONNX precision [float64]")
    p.add_argument("--split", choices=("auto", "blocks", "sessions", "random"), default="auto",
                   help="train/validation/test split: blocks of configurations (a recorded dataset), whole "
                        "sessions (several), random rows (only the virtual actuator's independent rows); "
                        "auto picks the honest one [auto]")
    p.add_argument("--baseline", choices=("ridge", "neighbours"), default=None,
                   help="train a baseline instead, on the same labels and split: ridge regression (what a linear "
                        "map gives) or k nearest neighbours (what look-up in the calibration set gives)")
    p.add_argument("--ridge", action="store_const", const="ridge", dest="baseline", help="the same as --baseline ridge")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the model card as JSON")


def run_baseline(ds, config: CalibrationConfig, args: argparse.Namespace) -> int:
    out = Path(args.output)
    try:
        model, card = calibrate_baseline(ds, args.baseline, config, dataset_path=args.dataset)
        model_path, card_path = write_baseline(model, card, out)
    except CalibrationError as exc:
        return _fail(str(exc))
    except OSError as exc:
        return _fail(f"cannot write {out}: {exc.strerror or exc}")
    if args.json:
        print(json.dumps(card, indent=2, default=json_default))
        return 0
    chosen = f"alpha {model.alpha:g}" if args.baseline == "ridge" else f"k {model.k}"
    print(f"{args.baseline} baseline {model_path} ({chosen}), card {card_path}")
    print(f"split: {card['split']['method']}; labels: {card.get('labels')}")
    for label, e in card["errors"].items():
        if e.get("n") and "marker_rmse_mm_overall" in e:
            print(f"{label:>12} (n={e['n']:>4}): marker RMSE {e['marker_rmse_mm_overall']:.3f} mm")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    try:
        ds = load_dataset(Path(args.dataset))
        config = CalibrationConfig(hidden=args.hidden, seed=args.seed, epochs=args.epochs,
                                   restarts=args.restarts, end_to_end=args.end_to_end, split=args.split)
        TrainbrConfig(hidden=args.hidden, epochs=args.epochs)  # validate early
        if args.end_to_end and ds.pose_targets is None:
            raise CalibrationError(f"{args.dataset}: no pose_targets in the dataset (needed for --end-to-end)")
    except (DatasetError, CalibrationError, TrainingError) as exc:
        return _fail(str(exc))
    out = Path(args.output)
    if out.exists() and out.is_dir():
        return _fail(f"{out} is a directory; give a model file name such as {out / 'model.onnx'}")
    if args.baseline:
        if args.end_to_end:
            return _fail(f"--baseline {args.baseline} predicts markers; it does not combine with --end-to-end")
        return run_baseline(ds, config, args)
    bar = None
    if not args.quiet:
        bar = tqdm(total=config.epochs * config.restarts, unit="epoch", desc="calibrate", file=sys.stderr,
                   dynamic_ncols=True)

    def progress(k: int, info: EpochInfo) -> None:
        if bar is not None:
            target = k * config.epochs + info.epoch
            if target > bar.n:
                bar.update(target - bar.n)
            bar.set_postfix_str(f"restart {k + 1}/{config.restarts} mse {info.mse:.2e} "
                                f"gamma {info.gamma:.1f} "
                                f"mu {info.mu:.0e}", refresh=False)

    def restart_done(k: int, summary: dict) -> None:
        if bar is not None:
            bar.update((k + 1) * config.epochs - bar.n)

    try:
        result = calibrate(ds, config, progress=progress, on_restart=restart_done, dataset_path=args.dataset)
        model_path, card_path = write_model(result, out, dtype=args.dtype)
    except (CalibrationError, TrainingError, NetworkError) as exc:
        return _fail(str(exc))
    except OSError as exc:
        return _fail(f"cannot write {out}: {exc.strerror or exc}")
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(json.dumps(result.card, indent=2, default=json_default))
    else:
        print(format_summary(result, model_path, card_path))
    return 0


def format_summary(result: CalibrationResult, model_path: Path, card_path: Path) -> str:
    card = result.card
    tr = card["training"]
    lines = [f"model {model_path} ({card['network']['n_inputs']}-{card['network']['hidden']}-"
             f"{card['network']['n_outputs']}, {result.kind}), card {card_path}",
             f"trained {tr['seconds']:.1f} s: restart {tr['chosen_restart'] + 1}/{len(tr['restarts'])}, "
             f"{tr['epochs']} epochs, stop {tr['stop_reason']}, gamma {tr['gamma']:.1f} of {tr['n_params']} parameters",
             f"split: {card['split']['method']} ({card['split']['description']}); labels: {card.get('labels')}"]
    for label, e in result.errors.items():
        if not e.get("n"):
            continue
        line = f"{label:>12} (n={e['n']:>4}): mse_scaled {e.get('mse_scaled', float('nan')):.3e}  nmse {e['nmse']:.3e}"
        if "marker_rmse_mm_overall" in e:
            per = " ".join(f"{v:.3f}" for v in e["marker_rmse_mm"].values())
            line += f"  marker RMSE {e['marker_rmse_mm_overall']:.3f} mm (per marker {per})"
        if "bone_rmse_mm_overall" in e:
            line += f"  bone RMSE {e['bone_rmse_mm_overall']:.3f} mm"
        lines.append(line)
        if "rmse_per_parameter" in e and label == "test":
            lines.append("    " + "  ".join(f"{k} {v['rmse']:.4g}{(' ' + v['unit']) if v['unit'] else ''}"
                                          for k, v in e["rmse_per_parameter"].items()))
    test = result.errors.get("test", {}).get("marker_rmse_mm_overall")
    for kind, b in card.get("baselines", {}).items():
        rmse = b["test"].get("marker_rmse_mm_overall")
        if rmse is None:
            continue
        ratio = f"; network / baseline {test / rmse:.2f}" if test else ""
        chosen = ", ".join(f"{k} {v:g}" for k, v in b["chosen"].items() if k in ("alpha", "k"))
        lines.append(f"{'baseline':>12} {kind} ({chosen}), same split, test marker RMSE {rmse:.3f} mm{ratio}")
    return "\n".join(lines)


def add_import_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.json", help="network transcribed from MATLAB (2018 softgripper layout)")
    p.add_argument("-o", "--output", default=None, help="ONNX model to write [FILE.onnx]")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64", help="ONNX precision [float64]")
    p.add_argument("--output-units", choices=("px", "mm"), default=None,
                   help="what the network outputs: image pixels or base-frame mm [the file's output_units, else px]")
    p.add_argument("--marker-order", choices=("tip-to-base", "base-to-tip"), default=None,
                   help="order of the output markers [the file's, else tip-to-base for pixels (the 2018 network)]")
    p.add_argument("--image-y", choices=("down", "up"), default=None, help="pixels: the image y axis [down]")
    p.add_argument("--pixels-from", default=None, metavar="TEXT",
                   help="pixels: the camera and footage the pixels were measured in [from the file's provenance]")
    p.add_argument("--image-size", default=None, metavar="WxH",
                   help="pixels: the image size, checked against the camera model at run time")


def _image_size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--image-size must be WIDTHxHEIGHT in pixels, got {text!r}") from None
    if w < 1 or h < 1:
        raise ConfigError(f"--image-size must be positive, got {text!r}")
    return w, h


def run_import(args: argparse.Namespace) -> int:
    # lazy: loads only when the command runs (keeps the CLI's start light)
    from softtwin.model.matlab_import import MatlabImportError, load_matlab_json, matlab_outputs
    from softtwin.model.onnx_export import export_onnx

    src = Path(args.file)
    out = Path(args.output) if args.output else src.with_suffix(".onnx")
    try:
        net = load_matlab_json(src)
        outputs = matlab_outputs(net, units=args.output_units,
                                 marker_order=args.marker_order.replace("-", "_") if args.marker_order else None,
                                 image_y=args.image_y, pixels_from=args.pixels_from,
                                 image_size_px=_image_size(args.image_size))
        net = net.with_names(output_units=outputs.units)
    except (MatlabImportError, ConfigError) as exc:
        return _fail(str(exc))
    if out.exists() and out.is_dir():
        return _fail(f"{out} is a directory; give a model file name such as {out / 'ref.onnx'}")
    try:
        sha = export_onnx(net, out, dtype=args.dtype, metadata={"softtwin.kind": "imported",
                                                               "source_sha256": net.meta.get("source_sha256", ""),
                                                               **outputs.metadata()})
        verification = verify_onnx_against_network(out, net)
        card = {"format": CARD_FORMAT, "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "kind": "imported",
                "source": {"file": str(src.resolve()), "sha256": net.meta.get("source_sha256"),
                           "provenance": net.meta.get("provenance"), "name": net.name,
                           "description": net.description},
                "network": {"architecture": "mlp-tanh-linear", "n_inputs": net.n_in, "hidden": net.hidden,
                            "n_outputs": net.n_out, "n_params": net.n_params,
                            "formula": net.meta.get("formula")},
                "model": {"file": out.name, "sha256": sha, "format": "onnx", "opset": 17, "dtype": args.dtype},
                "verification": verification,
                "input_names": list(net.input_names), "input_units": net.input_units,
                "output_names": list(net.output_names), "output_units": net.output_units,
                "outputs": outputs.metadata(), "software": software_versions()}
        write_json(card_path_for(out), card)
    except OSError as exc:
        return _fail(f"cannot write {out}: {exc.strerror or exc}")
    print(f"model {out} ({net.n_in}-{net.hidden}-{net.n_out}, {args.dtype}), card {card_path_for(out)}; "
          f"ONNX Runtime vs the formula on {verification['samples']} random inputs in range: "
          f"max relative error {verification['max_relative_error']:.2e}")
    print(f"outputs: {outputs.describe()}"
          + ("; run it with --camera-model CAM.json (softtwin camera model) to get mm" if outputs.in_pixels else ""))
    return 0


def verify_onnx_against_network(path: Path, net: MlpNetwork, samples: int = 1000, seed: int = 0) -> dict:
    """ORT outputs against the numpy formula on inputs uniform in each channel's mapminmax range."""
    # lazy: pulls in onnxruntime
    from softtwin.model.runtime import NetworkRuntime

    rt = NetworkRuntime(path, n_inputs=net.n_in)
    r = net.input_scaling.ranges()
    x = np.random.default_rng(seed).uniform(r[:, 0], r[:, 1], size=(samples, net.n_in))
    ref = net.forward(x)
    got = rt.run_batch(x).astype(np.float64)
    err = np.abs(got - ref)
    rel = err / np.maximum(np.abs(ref), np.finfo(np.float64).tiny)
    return {"samples": samples, "seed": seed, "max_abs_error": float(err.max()),
            "max_relative_error": float(rel.max())}
