"""Start-up recovery: `.active` files left by a recorder that died are finalized."""

from __future__ import annotations

import logging
from pathlib import Path

from softtwin.mcapio.records import RecordingError
from softtwin.mcapio.recover import recover
from softtwin.record.files import ACTIVE_SUFFIX, is_locked

log = logging.getLogger(__name__)


def recover_leftovers(folder: Path) -> list[str]:
    """Recover every unlocked `*.mcap.active` in `folder`; returns one line per file for the user.

    The `.active` file is removed only after its finalized copy was written
    and opened again; a file another recorder still holds is left alone.
    """
    lines: list[str] = []
    if not folder.is_dir():
        return lines
    for active in sorted(folder.glob("*.mcap" + ACTIVE_SUFFIX)):
        if is_locked(active):
            continue
        try:
            report = recover(active)
        except (RecordingError, OSError) as exc:
            lines.append(f"leftover {active.name} could not be recovered: {exc} (left in place)")
            continue
        active.unlink()
        lines.append(f"recovered leftover {active.name} -> {Path(report.dst).name} "
                     f"({report.messages} messages; stopped: {report.stop_reason})")
    return lines
