"""A faster ``add_message`` for mcap's `Writer` (mcap 1.6): the flight log's hot path.

A ground station flying 128 vehicles logs some 11,000 messages a second; mcap's ``Writer.add_message`` spends
about 30 us on each in Python (a `Message` object, nine struct calls, two seeks). `MessageAppender` writes the
same bytes into the writer's open chunk with one struct call, and keeps the writer's statistics and message
index exactly as ``add_message`` does, so the file is byte-for-byte the one the library writes
(tests/test_flightlog.py checks it). It reaches into the writer's private chunk builder and statistics; when
those are not there (another mcap version, no chunking) it falls back to the library's ``add_message``.
"""

from __future__ import annotations

import struct
from itertools import chain
from typing import Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

_OPCODE_MESSAGE = 0x05
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")      # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_FIELDS = 2 + 4 + 8 + 8


class _PackedMessageIndex(MessageIndex):
    """The same Message Index record, its entries packed with one struct call (mcap writes two per entry: at 128
    vehicles, some 25 channels each, that loop was a tenth of the log's cost)."""

    def write(self, stream: Any) -> None:
        records = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(records) * 16)
        stream.write(struct.pack(f"<{2 * len(records)}Q", *chain.from_iterable(records)))
        stream.finish_record()


class MessageAppender:
    """``append(channel_id, log_time, data, publish_time)`` = ``writer.add_message(...)`` with sequence 0."""

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        chunk: Any = getattr(writer, "_Writer__chunk_builder", None)
        stats: Any = getattr(writer, "_Writer__statistics", None)
        size: Any = getattr(writer, "_Writer__chunk_size", None)
        finalize: Any = getattr(writer, "_Writer__finalize_chunk", None)
        buffer = getattr(getattr(chunk, "record_writer", None), "_buffer", None)
        self.fast = None not in (chunk, stats, size, finalize, buffer)
        if self.fast:
            self._chunk, self._stats, self._chunk_size, self._finalize = chunk, stats, size, finalize
        else:
            self.append = writer.add_message      # type: ignore[method-assign]

    def append(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        stats, chunk = self._stats, self._chunk
        if stats.message_count == 0:
            stats.message_start_time = log_time
        elif log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        if chunk.num_messages == 0:
            chunk.message_start_time = log_time
        elif log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buffer: Any = chunk.record_writer._buffer      # (a new BytesIO after every chunk)
        offset = buffer.tell()
        index = chunk.message_indices.get(channel_id)
        if not index:
            index = chunk.message_indices[channel_id] = _PackedMessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, offset))
        chunk.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(_OPCODE_MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, 0, log_time,
                                        publish_time))
        buffer.write(data)
        if offset + 9 + _MESSAGE_FIELDS + len(data) > self._chunk_size:
            self._finalize()
