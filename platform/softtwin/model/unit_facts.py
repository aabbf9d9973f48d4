"""What a model card says about the unit it was calibrated on: the marker arc lengths measured then.

Markers are glued near, not exactly at, the design's places; a lab measures where they sit on the unit
at calibration, and the dataset records it (`dataset.meta.marker_s_mm` in the card). The shape stage
places the bones with these, not the profile's nominal places. Fixed markers (the base marker, the
frame's reference) keep the profile's place: they are where the design puts them by construction.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

from softtwin.profiles import RobotProfile

log = logging.getLogger(__name__)


def card_path_for(model_path: str | Path) -> Path:
    """`model.onnx` -> `model.card.json` beside it."""
    p = Path(model_path)
    return p.with_name((p.name[:-5] if p.name.endswith(".onnx") else p.name) + ".card.json")


def marker_s_from_card(card: object, profile: RobotProfile) -> tuple[float, ...] | None:
    """`marker_s_from_meta` of a parsed card's dataset."""
    dataset = card.get("dataset") if isinstance(card, dict) else None
    return marker_s_from_meta(dataset.get("meta") if isinstance(dataset, dict) else None, profile)


def marker_s_from_meta(meta: object, profile: RobotProfile) -> tuple[float, ...] | None:
    """The measured marker arc lengths of a dataset's metadata (fixed markers at the profile's place), or None
    when it names none or names something that cannot be the markers of this profile (warned)."""
    values = meta.get("marker_s_mm") if isinstance(meta, dict) else None
    if values is None:
        return None
    nominal = [float(s) for s in profile.markers.rest_s_mm]
    ok = (isinstance(values, list) and len(values) == len(nominal)
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values))
    if ok:
        s = [nominal[i] if i in profile.markers.fixed else float(v) for i, v in enumerate(values)]
        ok = all(b > a for a, b in zip(s, s[1:]))
    if not ok:
        log.warning("the model card's marker_s_mm %.80r is not %d increasing arc lengths: the shape stage "
                    "uses the profile's nominal marker places", values, len(nominal))
        return None
    return tuple(s)


def measured_marker_s_mm(model_path: str | Path | None, profile: RobotProfile) -> tuple[float, ...] | None:
    """The marker arc lengths measured at calibration, from the card beside `model_path`; None without a
    model, without a card, or with a card that does not parse or names none (warned when it is unreadable)."""
    if model_path is None:
        return None
    path = card_path_for(model_path)
    try:
        text = path.read_text()
    except OSError:
        return None
    try:
        card = json.loads(text)
    except ValueError as exc:
        log.warning("model card %s does not parse (%s): the shape stage uses the nominal marker places", path, exc)
        return None
    return marker_s_from_card(card, profile)
