"""Helpers the tests share (a uniquely named module: `conftest` names clash across folders)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

from softtwin.bus.ports import free_port
from softtwin.view.serve import rerun_executable


def softtwin_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "softtwin", *args]


def bus_flags(listen: str | None = None, connect: str | None = None) -> list[str]:
    flags = ["--no-multicast"]
    if listen:
        flags += ["--listen", listen]
    else:
        flags += ["--listen", f"tcp/127.0.0.1:{free_port()}"]
    if connect:
        flags += ["--connect", connect]
    return flags


def run_softtwin(*args: str, timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(softtwin_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env=dict(os.environ))


# The venv's own `rerun` binary (found through the rerun-sdk package, as `softtwin view` finds it), never PATH:
# the README's test command runs `.venv/bin/python -m pytest` without the venv on PATH.
RERUN = rerun_executable()
CHUNK_LINE = re.compile(r"^Chunk\(\S+\) with (\d+) rows \([^)]*\) - (\S+) - ", re.M)


def rrd_rows(path: Path) -> tuple[Counter, Counter, dict[str, set[str]]]:
    """(temporal rows, static rows, data columns) per entity, from `rerun rrd print -vv`."""
    out = subprocess.run([RERUN, "rrd", "print", "-vv", str(path)], capture_output=True, text=True,
                         check=True, timeout=60).stdout
    temporal, static, columns = Counter(), Counter(), {}
    starts = [m for m in CHUNK_LINE.finditer(out)]
    for i, m in enumerate(starts):
        block = out[m.end(): starts[i + 1].start() if i + 1 < len(starts) else len(out)]
        rows, entity = int(m.group(1)), m.group(2)
        (temporal if "kind: index" in block else static)[entity] += rows
        columns.setdefault(entity, set()).update(re.findall(r"component: (\S+)", block))
    return temporal, static, columns


def shown_mesh_frames(path: Path, rate_hz: float, tolerance_mm: float, robot: str = "f1") -> int:
    """Mesh frames the view keeps: within the viewer rate (a token bucket on log times) and with some vertex
    moved more than the tolerance since the frame last kept."""
    import numpy as np

    from softtwin.msgs import SchemaRegistry, type_from_encoding
    from softtwin.replay.timeline import Timeline
    from softtwin.view.rate import MeshBudget

    reg, budget, last, kept = SchemaRegistry.default(), MeshBudget(rate_hz), None, 0
    tl = Timeline([path], include=(f"softtwin/{robot}/mesh",))
    try:
        for s in tl.samples():
            if not budget.take(s.log_time_ns):
                continue
            v = np.asarray(reg.decode(type_from_encoding(s.encoding), s.payload)["positions_mm"], np.float32)
            if last is None or np.abs(v - last).max() > tolerance_mm:
                kept, last = kept + 1, v
    finally:
        tl.close()
    return kept
