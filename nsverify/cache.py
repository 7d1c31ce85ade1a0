"""A local cache of exact checks that already passed, so ``plan`` and ``bound`` need not
repeat a 40-second check of an unchanged certificate.

An entry is keyed by the sha256 of the certificate's bytes, the library's sha256, the
z3 option and the *checker version*: the sha256 of the trusted base's own source files
(``nsverify/checker`` and ``nsverify/artifacts``), so any change to the checker
invalidates every entry.  It stores the per-entry verdicts the checker returned; the
structural reading of the three inputs, the hash bindings and the spec checks
(grids, labelling) still run every time, and only the per-network exact checks are
taken from the cache.

The cache lives in ``$NSVERIFY_CACHE_DIR``, else ``$XDG_CACHE_HOME/nsverify``, else
``~/.cache/nsverify``; its files are private (mode 0600).  It is exactly as trustworthy
as the account that owns it: ``check-certificate`` and ``verify-plan --recheck`` never
read it, and ``--no-cache`` makes ``plan`` and ``bound`` check again.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from nsverify.artifacts import canonical_json, read_limited, sha256_hex, write_atomic
from nsverify.artifacts.strict import StrictError, loads_json
from nsverify.checker import EntryVerdict
from nsverify.errors import NsverifyError

__all__ = ["CACHE_FORMAT", "cache_dir", "checker_version", "key", "lookup", "store"]

CACHE_FORMAT = "nsverify-verification-cache/1"
_LIMIT = 1 << 30


def cache_dir() -> Path:
    """Where cached verdicts live (see the module docstring)."""
    if os.environ.get("NSVERIFY_CACHE_DIR"):
        return Path(os.environ["NSVERIFY_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nsverify"


@functools.cache
def checker_version() -> str:
    """sha256 over the trusted base's source files (name and bytes, sorted by name)."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted([*root.glob("checker/*.py"), *root.glob("artifacts/*.py")]):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def key(certificate: str | Path, library: str | Path, use_z3: bool) -> str | None:
    """The cache key of a check, or None when an input cannot even be read (the checker
    then reports it)."""
    try:
        cert = sha256_hex(read_limited(certificate, _LIMIT))
        manifest = loads_json(read_limited(Path(library) / "manifest.json", _LIMIT))
    except (OSError, ValueError, StrictError):
        return None
    record = {"certificate": cert, "library": sha256_hex(canonical_json(manifest)),
              "checker": checker_version(), "z3": use_z3}
    return sha256_hex(canonical_json(record))


def _path(name: str) -> Path:
    return cache_dir() / f"{name}.json"


def lookup(name: str) -> list[EntryVerdict] | None:
    """The verdicts stored under ``name``, or None (a missing or unreadable entry is a
    miss, never an error)."""
    try:
        doc = loads_json(read_limited(_path(name), _LIMIT))
        if doc.get("format") != CACHE_FORMAT or doc.get("key") != name:
            return None
        verdicts = [EntryVerdict(**row) for row in doc["entries"]]
    except (OSError, ValueError, StrictError, TypeError, KeyError, AttributeError):
        return None
    good = all(type(v.q) is int and type(v.P) is int and type(v.verified) is bool
               for v in verdicts)
    return verdicts if good else None


def store(name: str, verdicts: list[EntryVerdict]) -> Path | None:
    """Store the verdicts of a finished check; a cache that cannot be written is skipped."""
    doc: dict[str, Any] = {"format": CACHE_FORMAT, "key": name,
                           "entries": [asdict(v) for v in verdicts]}
    try:
        cache_dir().mkdir(parents=True, exist_ok=True, mode=0o700)
        write_atomic(_path(name), canonical_json(doc), mode=0o600)
    except (OSError, ValueError, NsverifyError):
        return None
    return _path(name)
