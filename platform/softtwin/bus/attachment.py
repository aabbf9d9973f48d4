"""Sample attachments: the softtwin sequence number and the replay marker.

A softtwin publisher attaches `b"stA1" + uint32 LE seq` (8 bytes). The
sequence number wraps at 2**32 (about 50 days at 1 kHz), which lets the
recorder keep it losslessly in the MCAP message `sequence` field.

The replayer wraps whatever attachment a sample had (softtwin, foreign or
none) as `b"stR1" + flag + original`, so a recorder can tell replayed
samples apart and, when asked to record them, store the original bytes:
payload, encoding and inner attachment stay bit-identical.
"""

from __future__ import annotations

import struct

SEQ_MAGIC = b"stA1"
REPLAY_MAGIC = b"stR1"
SEQ_LAYOUT = "softtwin-seq-v1"
_SEQ = struct.Struct("<4sI")
SEQ_MODULO = 1 << 32


def seq_attachment(seq: int) -> bytes:
    return _SEQ.pack(SEQ_MAGIC, seq % SEQ_MODULO)


def parse_seq(attachment: bytes | None) -> int | None:
    """The sequence number of a softtwin attachment, None for anything else."""
    if attachment is not None and len(attachment) == 8 and attachment[:4] == SEQ_MAGIC:
        return _SEQ.unpack(attachment)[1]
    return None


def wrap_replayed(original: bytes | None) -> bytes:
    if original is None:
        return REPLAY_MAGIC + b"\x00"
    return REPLAY_MAGIC + b"\x01" + original


def unwrap_replayed(attachment: bytes | None) -> tuple[bool, bytes | None]:
    """(was replayed, the original attachment)."""
    if attachment is None or len(attachment) < 5 or attachment[:4] != REPLAY_MAGIC:
        return False, attachment
    if attachment[4] == 0:
        return True, None
    return True, attachment[5:]
