"""Merging the ``softtwin.stats`` records of several files, and the drops they report.

Its own module because the rule is subtle (the last record of a session is its total,
``*_in_file`` counters add up, different sessions add up) and independent of MCAP.
"""

from __future__ import annotations

from .info_model import DropInfo, MetadataInfo


def _to_int(v: str) -> int | str:
    try:
        return int(v)
    except (TypeError, ValueError):
        try:
            x = float(v)
            return int(x) if x.is_integer() else v
        except (TypeError, ValueError):
            return v


def merge_stats(records: list[MetadataInfo], session_of: dict[str, str]) -> dict[str, int | str]:
    """Merge the ``softtwin.stats`` records of the files, in timeline order.

    The recorder writes its session counters so far into every file of a session, so
    within one session (same ``session_id``) the last file's record wins, except the
    per-file counters (``*_in_file``) which are summed. Records of different sessions
    (or of files without a session record) are summed.
    """
    per_session: dict[str, dict[str, int | str]] = {}
    for md in records:
        data = {k: _to_int(v) for k, v in md.data.items()}
        sid = session_of.get(md.file) or f"file:{md.file}"
        old = per_session.get(sid)
        if old is not None:
            for k, v in old.items():
                if k.endswith("_in_file") and isinstance(v, int) and isinstance(data.get(k), int):
                    data[k] = v + data[k]
        per_session[sid] = data
    merged: dict[str, int | str] = {}
    for data in per_session.values():
        for k, v in data.items():
            old = merged.get(k)
            if isinstance(v, int) and isinstance(old, int):
                merged[k] = old + v
            else:
                merged[k] = v  # first value, or a non-numeric one: the last wins
    return merged


def collect_drops(stats: dict[str, int | str]) -> DropInfo:
    d = DropInfo()
    for k, v in stats.items():
        if not isinstance(v, int):
            continue
        if k == "dropped_total":
            d.total = v
        elif k.startswith("dropped_"):
            d.by_reason[k[len("dropped_"):]] = v
        elif k.startswith(("dropped.", "type_change.")) and v:
            key = k.split(".", 1)[1]
            d.by_key[key] = d.by_key.get(key, 0) + v
        elif k == "decode_errors":
            d.decode_errors = v
    if "dropped_total" not in stats:
        d.total = sum(d.by_reason.values()) or sum(d.by_key.values())
    return d
