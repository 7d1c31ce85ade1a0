"""Artifacts: canonical JSON, hashing and atomic file output (signing lands with plans)."""

from nsverify.artifacts.canonical import canonical_json, sha256_hex
from nsverify.artifacts.files import atomic_path, write_atomic

__all__ = ["atomic_path", "canonical_json", "sha256_hex", "write_atomic"]
