"""Fault: the recorder's disk fills up (a small tmpfs as the output folder).

`softtwin record` must notice before the disk is too full to finalize, finish the
file with what it holds, say why it stopped (ENOSPC) on its status and in its exit
message, and exit with code 1; the file must read with the reference `mcap` reader and
`softtwin info`, with every sample up to the stop in order.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from softtwin.bus.ports import free_port
from st_helpers import run_softtwin, softtwin_cmd

pytestmark = pytest.mark.e2e
HERE = Path(__file__).parent
DISK_MB = 8
FILLER_MB = 3  # someone else's data: the recording gets the rest


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK_MB}m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root / CAP_SYS_ADMIN): {made.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_disk_full_finalizes_what_it_has_and_says_why(small_disk):
    (small_disk / "filler.bin").write_bytes(os.urandom(FILLER_MB << 20))
    out = small_disk / "full.mcap"
    port = free_port()
    rec = subprocess.Popen(softtwin_cmd("record", "softtwin/f1/**", "-o", str(out), "--compression", "none",
                                        "--no-multicast", "--listen", f"tcp/127.0.0.1:{port}"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    publisher = subprocess.Popen([sys.executable, str(HERE / "publish_streams.py"), "--connect",
                                  f"tcp/127.0.0.1:{port}", "--rate", "2000", "--seconds", "600", "--wait-match", "60"],
                                 stdout=subprocess.PIPE, text=True)
    try:
        rec_out, rec_err = rec.communicate(timeout=300)  # it ends by itself when the disk is full
    finally:
        publisher.kill()
        publisher.wait(timeout=30)
        if rec.poll() is None:
            rec.kill()
    assert rec.returncode == 1, rec_err[-3000:]
    assert "Traceback" not in rec_err
    summary = json.loads(rec_out.strip().splitlines()[-1])
    assert "ENOSPC" in summary["error"] and "finalized full.mcap" in summary["error"], summary
    assert "recording stopped: " in rec_err and "ENOSPC" in rec_err
    assert summary["files"] == [str(out)] and out.exists()
    assert not out.with_name(out.name + ".active").exists()

    # the reference reader opens it (summary and footer present) and every sample is there in order
    with open(out, "rb") as f:
        reader = make_reader(f)
        stats_record = {}
        for md in reader.iter_metadata():
            if md.name == "softtwin.stats":
                stats_record = dict(md.metadata)
        seqs = [m.sequence for _, c, m in reader.iter_messages(topics=["softtwin/f1/sensors/raw"])]
        summary_section = reader.get_summary()
    assert summary_section is not None and summary_section.statistics.message_count >= len(seqs) > 100
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "samples missing inside the file"
    assert "ENOSPC" in stats_record["error"]
    assert int(stats_record["written_total"]) == summary_section.statistics.message_count
    assert out.stat().st_size > (DISK_MB - FILLER_MB - 4) << 20, "stopped long before the disk was full"

    info = run_softtwin("info", str(out))
    assert info.returncode == 0, info.stderr
    assert "finalized" in info.stdout and "NOT FINALIZED" not in info.stdout
    assert "recorder error" in info.stdout and "ENOSPC" in info.stdout


def test_a_disk_too_full_to_start_is_refused_in_one_line(small_disk):
    (small_disk / "filler.bin").write_bytes(os.urandom((DISK_MB - 1) << 20))
    rec = run_softtwin("record", "softtwin/f1/**", "-o", str(small_disk / "never.mcap"), "--duration", "1",
                       "--no-multicast", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert rec.returncode != 0 and "Traceback" not in rec.stderr
    assert "ENOSPC" in rec.stderr and "never.mcap" not in {p.name for p in small_disk.iterdir()}
    assert not any(p.name.startswith("never") for p in small_disk.iterdir())
