"""The decisions of ``softtwin recover``: which definitions to write before each record.

A schema or channel lost in a corrupt chunk is restored from the source's summary when
it has one, or replaced by a placeholder, so the messages that use it are kept and every
reader opens the file. :class:`Recovery` makes those choices and hands the records to
the :class:`~softtwin.tools.recover_writer.IndexedWriter`.
"""

from __future__ import annotations

from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema

from .mcap_files import DecodedChunk, MessageHead, RawRecord
from .recover_report import RecoverReport
from .recover_writer import IndexedWriter

PLACEHOLDER_TOPIC_PREFIX = "softtwin.recovered/"


class Recovery:
    """The state of one recovery: the writer plus what was found and fixed."""

    def __init__(self, writer: IndexedWriter, fallback_schemas: dict, fallback_channels: dict, report: RecoverReport):
        self.w = writer
        self.fallback_schemas = fallback_schemas
        self.fallback_channels = fallback_channels
        self.report = report

    def _ensure_schema(self, schema_id: int, pending: list, defined: set) -> None:
        if schema_id == 0 or schema_id in self.w.schemas or schema_id in defined:
            return
        schema = self.fallback_schemas.get(schema_id)
        if schema is not None:
            self.report.restored_from_summary += 1
        else:
            schema = Schema(id=schema_id, name=f"unknown (schema {schema_id} lost in a corrupt chunk)", encoding="", data=b"")
            self.report.placeholders += 1
        pending.append(schema)
        defined.add(schema_id)

    def _ensure_channel(self, channel_id: int, pending: list, defined_schemas: set, defined_channels: set) -> None:
        if channel_id in self.w.channels or channel_id in defined_channels:
            return
        channel = self.fallback_channels.get(channel_id)
        if channel is not None:
            self.report.restored_from_summary += 1
        else:
            channel = Channel(
                id=channel_id,
                topic=f"{PLACEHOLDER_TOPIC_PREFIX}channel-{channel_id}",
                message_encoding="application/octet-stream",
                schema_id=0,
                metadata={
                    "softtwin.payload": "unknown",
                    "softtwin.recovery": "placeholder: the channel record was lost in a corrupt chunk",
                },
            )
            self.report.placeholders += 1
        self._ensure_schema(channel.schema_id, pending, defined_schemas)
        pending.append(channel)
        defined_channels.add(channel_id)

    def _write_pending(self, pending: list) -> None:
        for rec in pending:
            if isinstance(rec, Schema):
                self.w.add_schema(rec, write=True)
            else:
                self.w.add_channel(rec, write=True)

    def chunk(self, raw: RawRecord, chunk: Chunk, decoded: DecodedChunk) -> None:
        records = decoded.records
        pending: list = []
        schemas: set[int] = set()
        channels: set[int] = set()
        for _, rec in records:
            if isinstance(rec, Schema):
                schemas.add(rec.id)
            elif isinstance(rec, Channel):
                self._ensure_schema(rec.schema_id, pending, schemas)
                channels.add(rec.id)
            elif isinstance(rec, MessageHead):
                self._ensure_channel(rec.channel_id, pending, schemas, channels)
        self._write_pending(pending)
        for _, rec in records:
            if isinstance(rec, Schema):
                self.w.add_schema(rec, write=False)
            elif isinstance(rec, Channel):
                self.w.add_channel(rec, write=False)
        self.w.add_chunk(raw, chunk, decoded)

    def top_level(self, rec) -> None:
        w = self.w
        if isinstance(rec, Schema):
            if rec.id != 0 and rec.id not in w.schemas:
                w.add_schema(rec, write=True)
        elif isinstance(rec, Channel):
            if rec.id not in w.channels:
                pending: list = []
                self._ensure_schema(rec.schema_id, pending, set())
                self._write_pending(pending)
                w.add_channel(rec, write=True)
        elif isinstance(rec, Message):
            if rec.channel_id not in w.channels:
                pending = []
                self._ensure_channel(rec.channel_id, pending, set(), set())
                w.flush_loose()
                self._write_pending(pending)
            w.add_loose_message(rec)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec)
        elif isinstance(rec, Attachment):
            w.add_attachment(rec)
        # indexes, statistics, summary offsets: rebuilt, not copied
