"""Atomic output: write to a temporary file in the same folder, fsync, then rename.

A reader never sees a half-written artifact, and a crash leaves the old file intact.
The temporary file is created private (0600) and given its final mode just before the
rename: ordinary outputs get the mode an ordinary ``open()`` would give them,
``0o666 & ~umask``; private keys pass ``mode=PRIVATE`` and stay 0600 throughout.

>>> import pathlib, tempfile
>>> target = pathlib.Path(tempfile.mkdtemp()) / "out.json"
>>> write_atomic(target, b"{}")
>>> target.read_bytes(), oct(target.stat().st_mode & 0o777) == oct(default_mode())
(b'{}', True)
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from nsverify.errors import InputError

__all__ = ["PRIVATE", "atomic_path", "default_mode", "read_limited", "write_atomic"]

PRIVATE = 0o600


def _umask() -> int:
    """The process umask, read without changing it where the kernel reports it."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o077)  # no /proc: the round trip (briefly changes the umask)
    os.umask(mask)
    return mask


def default_mode() -> int:
    """The mode of a new ordinary file: ``0o666 & ~umask``."""
    return 0o666 & ~_umask()


def read_limited(path: str | os.PathLike[str], limit: int) -> bytes:
    """The bytes of the regular file ``path``, if it has at most ``limit`` of them.

    Raises ``OSError`` if it cannot be read and ``ValueError`` (saying why) for a device,
    a FIFO or a folder, or a file larger than ``limit``, so that ``/dev/zero`` given as
    an input is refused instead of read until memory runs out.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    with os.fdopen(fd, "rb") as handle:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError("it is not a regular file")
        if info.st_size > limit:
            raise ValueError(f"it has {info.st_size:,} bytes, more than the {limit:,} "
                             "accepted for it")
        data = handle.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"it has more than the {limit:,} bytes accepted for it")
    return data


def _cannot_write(target: Path, exc: OSError) -> InputError:
    return InputError(f"cannot write {target}: {exc.strerror or exc}",
                      hint="check the output path, the folder's permissions and the free "
                           "disk space.")


def _temporary(target: Path) -> tuple[int, str]:
    folder = target.parent
    if not folder.is_dir():
        raise InputError(f"cannot write {target}: the folder {folder} does not exist",
                         hint="create the folder first or choose another output path.")
    try:
        return tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise _cannot_write(target, exc) from None


def write_atomic(path: str | os.PathLike[str], data: bytes, mode: int | None = None) -> None:
    """Write ``data`` to ``path`` atomically; ``mode`` defaults to :func:`default_mode`.

    Failing to write (disk full, permissions) is an InputError naming the file.
    """
    target = Path(path)
    fd, tmp = _temporary(target)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fchmod(handle.fileno(), default_mode() if mode is None else mode)
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _cannot_write(target, exc) from None
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    For writers that want a file name (``numpy.savez``, safetensors) rather than bytes;
    ``mode`` as for :func:`write_atomic`.
    """
    target = Path(path)
    fd, tmp = _temporary(target)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as handle:
            os.fchmod(handle.fileno(), default_mode() if mode is None else mode)
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        raise _cannot_write(target, exc) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
