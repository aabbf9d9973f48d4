"""A PM QoS request on /dev/cpu_dma_latency: idle CPUs stay warm while a latency-critical node runs.

On an idle CPU Linux picks a sleep state; waking from it, and running code whose caches went cold
meanwhile, made every step of a stage at 200 Hz about 10x slower than the same step back to back
(`softtwin bench pipeline`: ffnn 13 us hot, 130 us after a 5 ms sleep; 56 us with the request held).
Writing a 32-bit limit in microseconds to /dev/cpu_dma_latency and keeping the file open tells the
kernel to use no idle state with a longer exit latency (0: poll), for every CPU of the machine, until
the file is closed (the process may end any way: the kernel drops the request with the file). This is
what tuned's latency-performance profile and cyclictest do. It costs power (idle CPUs spin) and
needs write access to the device (root, or a udev rule granting it).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from softtwin.errors import SofttwinError

DEVICE = Path("/dev/cpu_dma_latency")
MAX_US = 2_000_000_000


class CpuLatencyError(SofttwinError, RuntimeError):
    """The request cannot be made here (no device, no permission, a limit out of range)."""


class CpuLatencyRequest:
    """Holds the request while open; `close()` (or leaving the `with` block) gives it back."""

    def __init__(self, limit_us: int, device: Path = DEVICE) -> None:
        if not 0 <= int(limit_us) <= MAX_US:
            raise CpuLatencyError(f"--cpu-dma-latency must be 0..{MAX_US} us, got {limit_us}")
        self.limit_us = int(limit_us)
        self.device = Path(device)
        try:
            self._fd: int | None = os.open(self.device, os.O_WRONLY | os.O_CLOEXEC)
        except FileNotFoundError:
            raise CpuLatencyError(f"no {self.device} on this machine (a kernel without PM QoS)") from None
        except PermissionError:
            raise CpuLatencyError(f"no write access to {self.device}: run as root or grant it with a udev "
                                  f"rule (the node runs fine without it, only colder)") from None
        except OSError as exc:
            raise CpuLatencyError(f"cannot open {self.device}: {exc.strerror or exc}") from None
        try:
            os.write(self._fd, struct.pack("=i", self.limit_us))
        except OSError as exc:
            self.close()
            raise CpuLatencyError(f"{self.device} refused {self.limit_us} us: {exc.strerror or exc}") from None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "CpuLatencyRequest":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()
