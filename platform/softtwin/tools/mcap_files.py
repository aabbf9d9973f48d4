"""Shared helpers of the MCAP file tools.

- :class:`RecordingError`: the one exception the tools raise for a file they cannot use
  (not MCAP, empty, missing, unreadable manifest, ...), with a message meant for a person.
- :func:`session_files`: the files of a recording, given a single ``.mcap`` (or
  ``.mcap.active``), a split-session manifest ``NAME.session.json`` or a folder, so that a
  split session is treated as one timeline by info, recover and the replayer.
- :func:`open_mcap` and :class:`RecordScanner`: read the top-level records of an MCAP file
  one by one, stopping cleanly (with a reason and an offset) at the first truncated or
  corrupt record instead of raising from deep inside the ``mcap`` library.
- :func:`parse_record`, :func:`parse_chunk`, :func:`decode_chunk`: strict parsers built on
  the ``mcap`` record classes; every failure is a :class:`CorruptRecord`.
- :func:`read_summary`: the summary section of a finalized file (or ``None``).

Where the code lives: :mod:`.mcap_format` (constants, exceptions, opcode names),
:mod:`.sessions` (:func:`session_files`), :mod:`.mcap_scan` (:func:`open_mcap`,
:class:`RecordScanner`), :mod:`.mcap_parse` (:func:`parse_record`, :func:`parse_chunk`),
:mod:`.mcap_chunks` (:func:`decode_chunk`, :func:`compress`) and :mod:`.mcap_summary`
(:func:`read_summary`, :func:`read_message_index`). Import from here.
"""

from __future__ import annotations

# Everything below is re-exported (including names outside ``__all__``, such as
# RECORD_HEADER_SIZE or read_record_at): the tools and the replayer import from here.
from .mcap_chunks import DecodedChunk, MessageHead, compress, decode_chunk
from .mcap_format import (
    ATTACHMENT_TOPIC_PREFIX,
    FOOTER_RECORD_SIZE,
    MAGIC,
    RECORD_HEADER_SIZE,
    CorruptRecord,
    OutputExistsError,
    RecordingError,
    opcode_name,
)
from .mcap_parse import parse_chunk, parse_header, parse_record
from .mcap_scan import RawRecord, RecordScanner, open_mcap
from .mcap_summary import SummaryResult, read_message_index, read_record_at, read_summary
from .sessions import ACTIVE_SUFFIX, MANIFEST_SUFFIX, session_files

__all__ = [
    "MAGIC",
    "ATTACHMENT_TOPIC_PREFIX",
    "RecordingError",
    "OutputExistsError",
    "CorruptRecord",
    "RawRecord",
    "MessageHead",
    "RecordScanner",
    "session_files",
    "open_mcap",
    "parse_header",
    "parse_record",
    "parse_chunk",
    "decode_chunk",
    "DecodedChunk",
    "compress",
    "read_summary",
    "read_message_index",
    "opcode_name",
]
