"""The files of one recording session: `.active` while open, renamed when final.

Names cannot collide: a session refuses to start over an existing file, and
split files are `NAME-0000.mcap`, `NAME-0001.mcap`, ... tied together by
`NAME.session.json`. Each file is opened with an exclusive `flock`, so
start-up recovery never touches a file another recorder is still writing.
"""

from __future__ import annotations

import fcntl
import json
import os
from dataclasses import dataclass
from pathlib import Path

from softtwin.errors import SofttwinError

ACTIVE_SUFFIX = ".active"
MANIFEST_SUFFIX = ".session.json"


class OutputError(SofttwinError, ValueError):
    """An output path that cannot be used without losing or overwriting something."""


@dataclass(frozen=True)
class SessionPaths:
    """Where the files of a session named after `output` go."""

    output: Path
    split: bool

    def __post_init__(self) -> None:
        if self.output.suffix != ".mcap":
            raise OutputError(f"output must end in .mcap, got {self.output}")

    @property
    def folder(self) -> Path:
        return self.output.parent

    @property
    def name(self) -> str:
        return self.output.stem

    def file(self, index: int) -> Path:
        if index == 0 and not self.split:
            return self.output
        return self.folder / f"{self.name}-{index:04d}.mcap"

    @property
    def manifest(self) -> Path:
        return self.folder / f"{self.name}{MANIFEST_SUFFIX}"

    def check_free(self) -> None:
        """Refuse to start if any file of this session already exists."""
        taken = [p for p in (self.file(0), active(self.file(0)), self.manifest) if p.exists()]
        taken += sorted(self.folder.glob(f"{self.name}-[0-9][0-9][0-9][0-9].mcap*"))
        if taken:
            raise OutputError(f"{taken[0]} already exists; choose another -o name (nothing was overwritten)")


def active(path: Path) -> Path:
    return path.with_name(path.name + ACTIVE_SUFFIX)


def open_locked(path: Path):
    """Create `path` exclusively and hold an exclusive flock on it while it is written."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise
    return os.fdopen(fd, "wb", buffering=1 << 20)


def is_locked(path: Path) -> bool:
    """True when another process holds the writer lock of `path`."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_manifest(paths: SessionPaths, session_id: str, files: list[Path], finished: bool) -> None:
    """Atomically (re)write the manifest that ties split files into one session."""
    body = {"session_id": session_id, "name": paths.name, "files": [f.name for f in files], "finished": finished}
    tmp = paths.manifest.with_name(paths.manifest.name + ".tmp")
    tmp.write_text(json.dumps(body, indent=2) + "\n")
    os.replace(tmp, paths.manifest)
