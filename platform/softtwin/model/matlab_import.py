"""Import of a MATLAB-trained network transcribed to JSON (the 2018 softgripper layout).

Layout (see ../shared/data/softgripper-2018/ffnn-16-10-12.json): `input` and `output` hold the
mapminmax settings (`xoffset`, `gain` lists, `ymin` scalar), `b1` (hidden,), `IW1_1`
(hidden x n_in), `b2` (n_out,), `LW2_1` (n_out x hidden). Optional: `name`, `description`,
`provenance`, `input_names` / `output_names` (lists), `input_units` / `output_units`; for outputs in
pixels `image_y` ("down" | "up"), `marker_order` ("tip_to_base" | "base_to_tip"), `pixels_from` (text)
and `image_size_px` ([width, height]). Without them a pixel network is taken in the 2018 convention
(y down, marker 1 at the tip), its pixels from the camera its `provenance` names (`matlab_outputs`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from softtwin.errors import SofttwinError
from softtwin.model.network import MinMaxScaling, MlpNetwork, NetworkError


class MatlabImportError(SofttwinError, ValueError):
    """A network JSON file that is missing, unreadable or malformed."""


_META_KEYS = ("provenance", "formula", "input_order", "output_order", "image_y", "marker_order", "pixels_from",
              "image_size_px")


# The 2018 network's channel order ("sensor-major: s0.R,s0.G,s0.B,s0.C,s1.R,...,s3.C"): the same names
# as the bellows-finger profile's sensor channels.
def _default_input_names(n_in: int) -> tuple[str, ...]:
    if n_in % 4 == 0:
        return tuple(f"s{i}.{c}" for i in range(n_in // 4) for c in "rgbc")
    return tuple(f"x{i}" for i in range(n_in))


def _default_output_names(n_out: int) -> tuple[str, ...]:
    # 2018 order: m1.x, m1.y, ..., m6.x, m6.y (1-based, marker 1 at the tip, marker 6 at the base)
    if n_out % 2 == 0:
        return tuple(f"m{i + 1}.{c}" for i in range(n_out // 2) for c in "xy")
    return tuple(f"y{i}" for i in range(n_out))


def _get(d: dict, dotted: str, where: str):
    cur = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise MatlabImportError(f"{where}: missing key {dotted!r}")
        cur = cur[part]
    return cur


def _vector(d: dict, key: str, where: str, length: int | None = None) -> np.ndarray:
    raw = _get(d, key, where)
    try:
        a = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise MatlabImportError(f"{where}: {key} must be a list of numbers") from None
    if a.ndim != 1:
        raise MatlabImportError(f"{where}: {key} must be a flat list, got shape {a.shape}")
    if length is not None and a.shape[0] != length:
        raise MatlabImportError(f"{where}: {key} has {a.shape[0]} entries, expected {length}")
    if not np.all(np.isfinite(a)):
        raise MatlabImportError(f"{where}: {key} contains NaN or infinite values")
    return a


def _matrix(d: dict, key: str, where: str, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    raw = _get(d, key, where)
    if not isinstance(raw, list) or not raw or not all(isinstance(r, list) for r in raw):
        raise MatlabImportError(f"{where}: {key} must be a list of rows (a matrix)")
    if len({len(r) for r in raw}) != 1:
        raise MatlabImportError(f"{where}: {key} has rows of different lengths")
    try:
        a = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise MatlabImportError(f"{where}: {key} must contain numbers only") from None
    if (rows is not None and a.shape[0] != rows) or (cols is not None and a.shape[1] != cols):
        want = f"({rows if rows is not None else 'any'} x {cols if cols is not None else 'any'})"
        raise MatlabImportError(f"{where}: {key} is {a.shape[0]} x {a.shape[1]}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise MatlabImportError(f"{where}: {key} contains NaN or infinite values")
    return a


def _scalar(d: dict, key: str, where: str) -> float:
    raw = _get(d, key, where)
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not np.isfinite(raw):
        raise MatlabImportError(f"{where}: {key} must be a finite number")
    return float(raw)


def _names(d: dict, key: str, n: int, where: str) -> tuple[str, ...] | None:
    if key not in d:
        return None
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(s, str) for s in v) or len(v) != n:
        raise MatlabImportError(f"{where}: {key} must be a list of {n} strings")
    return tuple(v)


def network_from_matlab_dict(d: dict, where: str = "network") -> MlpNetwork:
    """An `MlpNetwork` from the parsed JSON object; shapes are cross-checked, errors name the key."""
    if not isinstance(d, dict):
        raise MatlabImportError(f"{where}: the top level must be a JSON object")
    w1 = _matrix(d, "IW1_1", where)
    hidden, n_in = w1.shape
    b1 = _vector(d, "b1", where, hidden)
    w2 = _matrix(d, "LW2_1", where, cols=hidden)
    n_out = w2.shape[0]
    b2 = _vector(d, "b2", where, n_out)
    scalings = []
    for side, n in (("input", n_in), ("output", n_out)):
        xo = _vector(d, f"{side}.xoffset", where, n)
        g = _vector(d, f"{side}.gain", where, n)
        if np.any(g == 0):
            raise MatlabImportError(f"{where}: {side}.gain contains 0 (mapminmax cannot be reversed)")
        scalings.append(MinMaxScaling(xo, g, _scalar(d, f"{side}.ymin", where)))
    meta = {k: d[k] for k in _META_KEYS if k in d}
    try:
        return MlpNetwork(
            input_scaling=scalings[0], w1=w1, b1=b1, w2=w2, b2=b2, output_scaling=scalings[1],
            input_names=_names(d, "input_names", n_in, where) or _default_input_names(n_in),
            output_names=_names(d, "output_names", n_out, where) or _default_output_names(n_out),
            input_units=str(d.get("input_units", "counts")), output_units=str(d.get("output_units", "px")),
            name=str(d.get("name", "")), description=str(d.get("description", "")), meta=meta)
    except NetworkError as exc:
        raise MatlabImportError(f"{where}: {exc}") from None


def load_matlab_json(path: str | Path) -> MlpNetwork:
    """Load a network JSON file; `MatlabImportError` with one clear line for any problem."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise MatlabImportError(f"network file {path} not found") from None
    except IsADirectoryError:
        raise MatlabImportError(f"{path} is a directory, not a network JSON file") from None
    except OSError as exc:
        raise MatlabImportError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        d = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise MatlabImportError(f"{path}: not a text (UTF-8) JSON file") from None
    except json.JSONDecodeError as exc:
        raise MatlabImportError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    net = network_from_matlab_dict(d, str(path))
    meta = dict(net.meta, source_file=path.name, source_sha256=hashlib.sha256(raw).hexdigest())
    return net.with_names(meta=meta)


def save_matlab_json(path: str | Path, net: MlpNetwork) -> None:
    """Write a network in the same layout (for exchange and round-trip tests)."""
    d = net.to_dict()
    d.update({k: v for k, v in net.meta.items() if k in _META_KEYS})
    Path(path).write_text(json.dumps(d, indent=1))


def provenance_text(provenance) -> str:
    """One line naming where a network (and so its pixels) came from."""
    if isinstance(provenance, dict):
        parts = [str(provenance[k]) for k in ("repository", "path") if provenance.get(k)]
        text = " ".join(parts)
        if provenance.get("commit"):
            text += f" @ {provenance['commit']}"
        if provenance.get("date"):
            text += f" ({provenance['date']})"
        return text.strip()
    return str(provenance or "").strip()


def matlab_outputs(net: MlpNetwork, *, units: str | None = None, marker_order: str | None = None,
                   image_y: str | None = None, pixels_from: str | None = None,
                   image_size_px: tuple[int, int] | None = None):
    """What the imported network outputs (`softtwin.model.outputs.ModelOutputs`): the arguments, else the
    JSON's own keys, else the 2018 convention (pixels, y down, tip to base, the camera of its provenance)."""
    # lazy: pulls in onnxruntime
    from softtwin.model.outputs import ModelOutputs, ModelOutputsError

    meta = net.meta
    units = units or net.output_units or "px"
    order = marker_order or meta.get("marker_order") or ("tip_to_base" if units == "px" else "base_to_tip")
    size = image_size_px or meta.get("image_size_px")
    if units == "px" and not pixels_from:
        pixels_from = meta.get("pixels_from") or ""
        if not pixels_from:
            origin = provenance_text(meta.get("provenance"))
            pixels_from = (f"the camera of the footage this network was trained on ({origin})" if origin
                           else f"an unnamed camera (network file {meta.get('source_file', '?')} names none)")
    try:
        return ModelOutputs(kind="markers", units=units, marker_order=order,
                            image_y=image_y or meta.get("image_y") or "down",
                            pixels_from=(pixels_from or "") if units == "px" else "",
                            image_size_px=tuple(int(v) for v in size) if size is not None else None)
    except (ModelOutputsError, TypeError, ValueError) as exc:
        raise MatlabImportError(f"network outputs: {exc}") from None
