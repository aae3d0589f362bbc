"""Bounded reading of untrusted MCAP files: record walk, capped chunk decompression, checks
(design §5.7, §8).

The mcap library trusts what a file says: a record's u64 length, a chunk's declared size and
the zstd frame's own content size (``zstandard.decompress`` honours the frame header over its
``max_output_size``), so a 65 KB file could make it allocate gigabytes. Everything here reads
one top-level record at a time (at most :data:`MAX_RECORD_BYTES`) and decompresses a chunk
into at most :data:`MAX_CHUNK_BYTES` (our writer closes chunks at 256 KiB), so a damaged or
hostile file costs bounded memory and raises :class:`LogFileError` with one line naming the
problem. ``check_log`` runs before the log tools hand a file to the mcap reader; ``recover``
(``gcs_tools.flightlog.flight_log``) walks with the same functions.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO

MAGIC = b"\x89MCAP0\r\n"
MAX_RECORD_BYTES = 64 * 2**20   # any top-level record (a chunk's compressed bytes included)
MAX_CHUNK_BYTES = 64 * 2**20    # a chunk's uncompressed size
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_CHUNK, OP_CHUNK_INDEX, OP_DATA_END = (
    0x01, 0x02, 0x03, 0x04, 0x06, 0x08, 0x0F)
_REC_HEAD = struct.Struct("<BQ")


class LogFileError(ValueError):
    """A file the log tools refuse; the message is one line naming the problem."""


@dataclass(frozen=True, slots=True)
class RawRecord:
    offset: int
    opcode: int
    body: bytes


def file_size(f: IO[bytes]) -> int:
    pos = f.tell()
    f.seek(0, 2)
    size = f.tell()
    f.seek(pos)
    return size


def read_magic(f: IO[bytes]) -> None:
    """Check the leading magic (the file position ends after it)."""
    f.seek(0)
    head = f.read(len(MAGIC))
    if not head:
        raise LogFileError("empty file, not an MCAP log")
    if head != MAGIC:
        raise LogFileError("not an MCAP log (bad magic at offset 0)")


class Truncated(LogFileError):
    """The file ends inside a record (``offset`` = where the incomplete record starts)."""

    def __init__(self, offset: int, what: str) -> None:
        super().__init__(f"truncated at offset {offset} ({what})")
        self.offset = offset


def walk_records(f: IO[bytes], size: int) -> Iterator[RawRecord]:
    """Top-level records from the current position to the footer (inclusive) or the end.

    Raises :class:`Truncated` at an incomplete record and :class:`LogFileError` at one longer
    than :data:`MAX_RECORD_BYTES`; stops after the footer."""
    while True:
        off = f.tell()
        if off >= size:
            return
        head = f.read(_REC_HEAD.size)
        if len(head) < _REC_HEAD.size:
            raise Truncated(off, "record header cut short")
        opcode, length = _REC_HEAD.unpack(head)
        if length > size - off - _REC_HEAD.size:
            raise Truncated(off, f"record 0x{opcode:02x} claims {length} bytes, {size - off - 9} left")
        if length > MAX_RECORD_BYTES:
            raise LogFileError(f"record 0x{opcode:02x} at offset {off} is {length} bytes "
                               f"(> {MAX_RECORD_BYTES} refused)")
        yield RawRecord(off, opcode, f.read(length))
        if opcode == OP_FOOTER:
            return


def chunk_data(chunk: object) -> bytes:
    """Decompressed, CRC-checked records of a parsed ``mcap.records.Chunk``, at most
    :data:`MAX_CHUNK_BYTES` whatever the chunk or its compressed frame claims."""
    declared = int(chunk.uncompressed_size)  # type: ignore[attr-defined]
    if declared > MAX_CHUNK_BYTES:
        raise LogFileError(f"chunk declares {declared} uncompressed bytes (> {MAX_CHUNK_BYTES} refused)")
    compression, data = chunk.compression, chunk.data  # type: ignore[attr-defined]
    if compression == "zstd":
        import zstandard

        try:
            out = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True).read(declared + 1)
            # the mcap reader decompresses with the frame's own size: it must agree
            frame_size = zstandard.frame_content_size(data)
        except zstandard.ZstdError as exc:
            raise LogFileError(f"corrupt zstd chunk ({exc})") from None
        if frame_size not in (-1, declared):
            raise LogFileError(f"chunk's zstd frame claims {frame_size} bytes, the chunk {declared}")
    elif compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=declared + 1)
        except RuntimeError as exc:
            raise LogFileError(f"corrupt lz4 chunk ({exc})") from None
    elif compression == "":
        out = data
    else:
        raise LogFileError(f"chunk compression {compression!r} unsupported")
    if len(out) != declared:
        raise LogFileError(f"chunk decompresses to {'more than ' if len(out) > declared else ''}"
                           f"{min(len(out), declared)} bytes, declares {declared}")
    crc = chunk.uncompressed_crc  # type: ignore[attr-defined]
    if crc and zlib.crc32(out) != crc:
        raise LogFileError("chunk CRC mismatch (bit-flipped data)")
    return bytes(out)


def parse_record(opcode: int, body: bytes) -> object | None:
    """The ``mcap.records`` object of a record we use (None for the rest); LogFileError when
    its body does not parse."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema

    kinds = {0x03: Schema, 0x04: Channel, 0x05: Message, OP_CHUNK: Chunk, 0x09: Attachment, 0x0C: Metadata}
    kind = kinds.get(opcode)
    if kind is None:
        return None
    stream = ReadDataStream(BytesIO(body))
    try:
        rec = kind.read(stream, len(body)) if kind is Message else kind.read(stream)  # type: ignore[attr-defined]
    except Exception as exc:  # the library raises struct/EndOfFile/Unicode errors on bad bodies
        raise LogFileError(f"malformed {kind.__name__} record ({type(exc).__name__})") from None
    if stream.count != len(body) and kind is not Message:
        raise LogFileError(f"malformed {kind.__name__} record ({len(body) - stream.count} stray bytes)")
    return rec


def chunk_records(chunk: object) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records inside a chunk (bounded, see :func:`chunk_data`)."""
    data = chunk_data(chunk)
    off = 0
    while off < len(data):
        if off + _REC_HEAD.size > len(data):
            raise LogFileError("chunk ends inside a record header")
        opcode, length = _REC_HEAD.unpack_from(data, off)
        off += _REC_HEAD.size
        if length > len(data) - off:
            raise LogFileError(f"record inside a chunk claims {length} bytes, {len(data) - off} left")
        yield opcode, data[off:off + length]
        off += length


def _check_chunk_index(body: bytes, chunks: dict[int, int]) -> None:
    """The seeking reader follows chunk indexes blindly: each must point at a chunk we checked."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.records import ChunkIndex

    try:
        idx = ChunkIndex.read(ReadDataStream(BytesIO(body)))
    except Exception as exc:
        raise LogFileError(f"malformed ChunkIndex record ({type(exc).__name__})") from None
    if chunks.get(idx.chunk_start_offset) != idx.chunk_length:
        raise LogFileError(f"chunk index points at offset {idx.chunk_start_offset}, where no such chunk is")


def check_log(f: IO[bytes]) -> None:
    """Refuse (``LogFileError``) a file the mcap reader must not be given: no magic, a record
    cut short or too large, a chunk that does not decompress within its declared size or fails
    its CRC, a malformed schema/channel/metadata record, a chunk index pointing elsewhere, no
    footer or no trailing magic. (A message's body is only bounds-checked here: its contents
    are the tools' to judge.)"""
    size = file_size(f)
    read_magic(f)
    footer = False
    chunks: dict[int, int] = {}  # offset -> record length, for the summary's chunk indexes
    for rec in walk_records(f, size):
        if rec.opcode == OP_FOOTER:
            footer = True
            break
        if rec.opcode == OP_CHUNK_INDEX:
            _check_chunk_index(rec.body, chunks)
            continue
        parsed = parse_record(rec.opcode, rec.body)
        if rec.opcode == OP_CHUNK:
            chunks[rec.offset] = len(rec.body) + _REC_HEAD.size
            for opcode, body in chunk_records(parsed):
                if opcode in (OP_SCHEMA, OP_CHANNEL):  # few; messages are only bounds-checked
                    parse_record(opcode, body)
    if not footer:
        raise LogFileError("no footer (a killed writer?): run `marscoax log recover` first")
    if f.read(len(MAGIC)) != MAGIC:
        raise LogFileError("no trailing magic after the footer")
    f.seek(0)
