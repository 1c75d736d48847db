"""Bytes of a log file as whole lines, plain or gzip, tolerant of a cut at the end.

Both readers (run log, CARMEN) need the same thing: every *whole* line of a file that may still
be being written, or may have been cut by a crash, and may be gzip-compressed (possibly
truncated mid-stream). ``zlib.decompressobj`` is used instead of ``gzip.open`` because the
latter raises on a truncated stream and loses the data it had decompressed; the decompressor
object hands back everything before the cut and is fed again when the file grows.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

from sensors.errors import LogFormatError

GZIP_MAGIC = b"\x1f\x8b"
_CHUNK = 1 << 20


class GzipStream:
    """Incremental gunzip of one or more concatenated gzip members."""

    def __init__(self, path: Path) -> None:
        self._path = path
        self._d = zlib.decompressobj(wbits=31)
        self._in_member = False

    def feed(self, data: bytes) -> bytes:
        out: list[bytes] = []
        while data:
            self._in_member = True
            try:
                out.append(self._d.decompress(data))
            except zlib.error as exc:
                raise LogFormatError(str(self._path), None, f"corrupt gzip data: {exc}") from exc
            if not self._d.eof:
                break
            # End of one member: what follows may be another member (gzip allows that).
            data = self._d.unused_data
            self._d = zlib.decompressobj(wbits=31)
            self._in_member = False
        return b"".join(out)

    @property
    def complete(self) -> bool:
        """False when the stream stops inside a member (a truncated .gz)."""
        return not self._in_member


@dataclass
class LineSplitter:
    """Turns a growing byte stream into whole lines; keeps the unfinished tail."""

    pending: bytes = b""
    next_lineno: int = 1

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        buf = self.pending + data
        parts = buf.split(b"\n")
        self.pending = parts.pop()
        first = self.next_lineno
        self.next_lineno += len(parts)
        return [(first + i, p[:-1] if p.endswith(b"\r") else p) for i, p in enumerate(parts)]


@dataclass
class FileLines:
    """A whole file read once: its whole lines and what came after the last newline."""

    lines: list[tuple[int, bytes]]  # (1-based line number, bytes without the newline)
    tail: bytes  # bytes after the last newline ("" when the file ends with one)
    tail_lineno: int
    gzip: bool
    gzip_truncated: bool


def read_file_lines(path: Path) -> FileLines:
    """Every whole line of ``path`` (gzip detected by its magic bytes, not by its name)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(str(path), None, f"cannot read: {exc.strerror or exc}") from exc
    is_gz = raw[:2] == GZIP_MAGIC
    truncated = False
    if is_gz:
        stream = GzipStream(path)
        data = stream.feed(raw)
        truncated = not stream.complete
    else:
        data = raw
    splitter = LineSplitter()
    lines = splitter.feed(data)
    return FileLines(lines, splitter.pending, splitter.next_lineno, is_gz, truncated)


def decode_line(path: Path, lineno: int, line: bytes) -> str:
    """The line as text; a byte that is not UTF-8 is an error naming the line."""
    try:
        return line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise LogFormatError(
            str(path), lineno, f"not UTF-8 text (byte {exc.start + 1} of the line)"
        ) from exc


class FileTail:
    """Follows a file that is still being written: each ``poll`` returns its new whole lines."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh = None
        self._gz: GzipStream | None = None
        self._sniffed = b""
        self._splitter = LineSplitter()

    def poll(self) -> list[tuple[int, bytes]]:
        if self._fh is None:
            try:
                self._fh = open(self.path, "rb")  # noqa: SIM115 - kept open while following
            except FileNotFoundError:
                return []
        data = self._fh.read(_CHUNK)
        chunks = []
        while data:
            chunks.append(data)
            data = self._fh.read(_CHUNK)
        data = b"".join(chunks)
        if not data:
            return []
        if self._gz is None and self._sniffed is not None:
            # The first two bytes decide plain or gzip; wait until both are there.
            self._sniffed += data
            if len(self._sniffed) < 2:
                return []
            data, self._sniffed = self._sniffed, None
            if data[:2] == GZIP_MAGIC:
                self._gz = GzipStream(self.path)
        if self._gz is not None:
            data = self._gz.feed(data)
        return self._splitter.feed(data)

    @property
    def pending(self) -> bytes:
        return self._splitter.pending

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
