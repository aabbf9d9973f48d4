"""A pseudo-terminal reached through a stable symlink: the serial port of an emulated board.

The emulator keeps the master side; a reader opens `path`, a symlink to the current slave
(`/dev/pts/N`), exactly as it would open `/dev/ttyUSB0`. The slave stays open on our side too,
so the master never sees EIO while no reader is attached. `unplug` closes both sides and removes
the symlink (a board pulled out); `plug` again makes a new pty at the same path. The symlink is
replaced atomically, and a path that exists and is not a symlink is never replaced.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import tty
from pathlib import Path


class PtyLink:
    def __init__(self, link: str | os.PathLike | None = None, prefix: str = "softtwin-pty-",
                 name: str = "board") -> None:
        self._tmpdir: str | None = None
        if link is None:
            self._tmpdir = tempfile.mkdtemp(prefix=prefix)
            link = Path(self._tmpdir) / name
        self.link = Path(link)
        self.master: int | None = None
        self.slave: int | None = None
        self.device: str | None = None
        if os.path.lexists(self.link) and not os.path.islink(self.link):
            raise ValueError(f"{self.link} exists and is not a symlink; refusing to replace it")

    @property
    def path(self) -> str:
        return str(self.link)

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def plug(self) -> int:
        """A new pty behind the symlink; returns the master fd (raw mode: no echo, no CR/LF mapping)."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self.master, self.slave = master, slave
        self.device = os.ttyname(slave)
        self.link.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.device, tmp)
        os.replace(tmp, self.link)
        return master

    def unplug(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None
        try:
            if os.path.islink(self.link):
                os.unlink(self.link)
        except OSError:
            pass

    def close(self) -> None:
        """Unplug and remove the private folder of the symlink, if this link made one."""
        self.unplug()
        if self._tmpdir:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None
