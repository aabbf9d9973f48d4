"""The recorder never writes outside its output folder, whatever key or robot id comes over the bus.

Hostile keys are published to a real `softtwin record -o DIR/name.mcap`; the whole tmp root is
walked before and after: every new file is inside DIR, and hostile keys live only as channel
names inside the MCAP file. Remote `start?name=` with a path is refused and creates nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from netns_hosts import HostProcess

from softtwin import keys
from softtwin.bus.ports import free_port
from softtwin.bus.session import BusConfig, open_session
from st_helpers import softtwin_cmd

pytestmark = pytest.mark.e2e

HOSTILE = (
    "softtwin/../../etc/armature",
    "softtwin/%2e%2e/x",
    "softtwin/f1/../../x",
    "softtwin/" + "a" * 300 + "/armature",
    "softtwin/ünï😀/armature",
    "softtwin/.\\..\\x/sensors/raw",
    "softtwin/~/.ssh/authorized_keys",
    "softtwin/f1/armature/../../../../../../tmp/evil.mcap",
)
ARMATURE_ENCODING = "application/cdr;" + keys.stream("armature").type_name


def tree(root: Path) -> set[Path]:
    """Every file and folder under root (symlinks not followed)."""
    found = set()
    for folder, dirs, files in os.walk(root):
        for name in (*dirs, *files):
            found.add(Path(folder, name))
    return found


def start_recorder(out: Path, port: int, *extra: str, cwd: Path | None = None) -> HostProcess:
    cmd = softtwin_cmd("record", "-o", str(out), "--no-multicast", "--listen", f"tcp/127.0.0.1:{port}", *extra)
    proc = HostProcess(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd),
                       "record")
    proc.wait_line("err", "Ctrl-C to stop", timeout=60)
    return proc


def test_hostile_keys_are_only_channel_names_inside_the_file(tmp_path):
    root = tmp_path / "root"
    out_dir = root / "out"
    out_dir.mkdir(parents=True)
    (root / "etc").mkdir()
    before = tree(tmp_path)
    port = free_port()
    rec = start_recorder(out_dir / "name.mcap", port)
    session = open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=(), multicast=False))
    try:
        probe = session.declare_publisher(HOSTILE[0])
        end = time.monotonic() + 30
        while not probe.matching_status.matching:
            assert time.monotonic() < end, "the recorder never matched"
            time.sleep(0.05)
        for i, key in enumerate(HOSTILE):
            session.put(key, f"raw-{i}".encode())
            session.put(key, f"cdr-{i}".encode(), encoding=ARMATURE_ENCODING)  # not CDR: kept or refused
        time.sleep(1.0)
    finally:
        session.close()
        summary = rec.stop()
    created = tree(tmp_path) - before
    assert created, "the recorder wrote nothing"
    outside = sorted(p for p in created if out_dir not in p.parents)
    assert outside == [], f"files outside {out_dir}: {outside}"
    assert {p.name for p in created} == {"name.mcap"}, sorted(created)
    # the raw samples are written, the second type on each key is refused and counted
    assert (summary["received"], summary["written"], summary["dropped"]) == (2 * len(HOSTILE), len(HOSTILE),
                                                                            len(HOSTILE)), summary
    with open(out_dir / "name.mcap", "rb") as f:
        reader = make_reader(f)
        topics = {channel.topic for _, channel, _ in reader.iter_messages()}
    assert topics == set(HOSTILE), topics ^ set(HOSTILE)


def test_remote_start_with_a_path_in_the_name_is_refused_and_creates_nothing(tmp_path):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    before = tree(tmp_path)
    port = free_port()
    rec = start_recorder(out_dir / "base.mcap", port, "--idle")
    session = open_session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=(), multicast=False))
    answers = {}
    try:
        for name in ("../evil", "../../etc/evil.mcap", "/tmp/evil", "..", ".hidden", "a/b", "ünï", "x" * 300):
            replies = []
            end = time.monotonic() + 30
            while not replies:
                assert time.monotonic() < end, "no answer from the recorder's start queryable"
                replies = [r for r in session.get(f"{keys.control_key('recorder', 'start')}?name={name}",
                                                  timeout=5) if r.ok is not None]
            answers[name] = json.loads(replies[0].ok.payload.to_bytes())
    finally:
        session.close()
        rec.stop()
    for name, answer in answers.items():
        assert answer["ok"] is False and "invalid name" in answer["error"], (name, answer)
    assert tree(tmp_path) - before == set(), sorted(tree(tmp_path) - before)


def test_output_path_with_dotdot_is_the_path_the_os_resolves_and_absolute_paths_work(tmp_path):
    """`-o` is the operator's own path (documented): `..` and absolute paths mean what the OS says."""
    work = tmp_path / "work"
    (work / "sub").mkdir(parents=True)
    before = tree(tmp_path)
    port = free_port()
    rec = start_recorder(Path("sub/../rel.mcap"), port, "--duration", "0.5", cwd=work)
    rec.p.wait(timeout=60)
    rec.stop()
    port = free_port()
    absolute = tmp_path / "abs.mcap"
    rec = start_recorder(absolute, port, "--duration", "0.5", cwd=work)
    rec.p.wait(timeout=60)
    rec.stop()
    created = {p.relative_to(tmp_path) for p in tree(tmp_path) - before}
    assert created == {Path("work/rel.mcap"), Path("abs.mcap")}, created
    missing = subprocess.run(softtwin_cmd("record", "-o", str(tmp_path / "no" / "such" / "x.mcap"), "--no-multicast",
                                          "--duration", "0.5"), check=False, capture_output=True, text=True,
                             timeout=60)
    assert missing.returncode == 0 and "Traceback" not in missing.stderr, missing.stderr
    assert (tmp_path / "no" / "such" / "x.mcap").is_file()  # missing folders are made, as documented
