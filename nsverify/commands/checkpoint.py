"""Checkpoints of long runs: a JSON-lines file, one header line, then one row per result.

:func:`open_checkpoint` opens the file for appending *without following a symbolic
link* (``O_NOFOLLOW``; a link, a FIFO or a device there is refused, so no other file can
be overwritten through it), keeps the longest good prefix -- the header of the same
inputs, then complete rows that ``accept`` takes, up to the first bad one -- and
truncates everything after it, so that rows appended now are never glued to a torn
line and lost on the next resume.  A checkpoint of other inputs is started afresh; a
file that is not a checkpoint at all is refused rather than overwritten.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from nsverify.artifacts.strict import StrictError, loads_json
from nsverify.errors import UsageError

__all__ = ["Resumed", "open_checkpoint"]


@dataclass(frozen=True)
class Resumed:
    """An open checkpoint: ``handle`` appends after the good ``rows``; ``dropped`` bytes
    of a torn or bad tail were cut; ``stale`` if it held another run's rows."""

    handle: TextIO
    rows: tuple[dict[str, Any], ...]
    dropped: int
    stale: bool


def _open(path: Path) -> int:
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(path, flags, 0o666)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UsageError(f"refusing the checkpoint {path}: it is a symbolic link, and a "
                             "checkpoint is never written through a link (it could "
                             "overwrite the file it points to)",
                             hint=f"remove {path} (or choose another --certificate).") from None
        raise UsageError(f"cannot open the checkpoint {path}: {exc.strerror}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise UsageError(f"refusing the checkpoint {path}: it is not a regular file",
                         hint=f"remove {path} (or choose another --certificate).")
    os.set_blocking(fd, True)
    return fd


def _read(fd: int) -> bytes:
    chunks = []
    while chunk := os.read(fd, 1 << 20):
        chunks.append(chunk)
    return b"".join(chunks)


def _json(line: bytes) -> Any:
    try:
        return loads_json(line)
    except StrictError:
        return None


def _header_end(path: Path, data: bytes, header: dict[str, Any], format_: str) -> int | None:
    """Where the rows start if ``data`` is this run's checkpoint; None to start afresh."""
    first, newline, _ = data.partition(b"\n")
    doc = _json(first) if newline else None
    if doc == header:
        return len(first) + 1
    if not data.strip() or (not newline and _header_line(header).startswith(data)) or (
            isinstance(doc, dict) and doc.get("format") == format_):
        return None  # empty, a torn header, or a checkpoint of other inputs
    raise UsageError(f"refusing to overwrite {path}: it exists and is not a checkpoint "
                     f"({format_})",
                     hint=f"remove {path} or choose another --certificate.")


def _header_line(header: dict[str, Any]) -> bytes:
    return (json.dumps(header) + "\n").encode("utf-8")


def _good_rows(data: bytes, start: int,
               accept: Callable[[Any], bool]) -> tuple[int, list[dict[str, Any]]]:
    """The end of the last good row and the good rows (complete, accepted, in order)."""
    rows, end = [], start
    while (newline := data.find(b"\n", end)) >= 0:
        row = _json(data[end:newline])
        if not accept(row):
            break
        rows.append(row)
        end = newline + 1
    return end, rows


def open_checkpoint(path: str | os.PathLike[str], header: dict[str, Any], format_: str,
                    accept: Callable[[Any], bool]) -> Resumed:
    """Open (or create) the checkpoint at ``path`` for this run, as the module says."""
    target = Path(path)
    fd = _open(target)
    try:
        data = _read(fd)
        start = _header_end(target, data, header, format_)
        end, rows = _good_rows(data, start, accept) if start is not None else (0, [])
        os.ftruncate(fd, end)
        os.lseek(fd, end, os.SEEK_SET)
        handle = os.fdopen(fd, "w", encoding="utf-8")
    except BaseException:
        os.close(fd)
        raise
    if start is None:
        handle.write(_header_line(header).decode("utf-8"))
        handle.flush()
    stale = start is None and bool(data.strip())
    return Resumed(handle, tuple(rows), len(data) - end if start is not None else 0, stale)
