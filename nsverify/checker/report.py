"""``check_certificate``: verify a certificate against its library and spec.

The report lists every global check and every entry with its verdict and reason; it is
never a bare bool.  ``Report.verified`` is true iff everything holds.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from nsverify.checker.entries import Box, EntryVerdict, check_entry
from nsverify.checker.inputs import (
    LibraryData,
    SpecData,
    read_certificate,
    read_library,
    read_spec,
)
from nsverify.checker.labelling import aligned_problems

__all__ = ["Check", "Report", "check_certificate"]


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    reason: str


@dataclass(frozen=True)
class Report:
    certificate_sha256: str
    checks: tuple[Check, ...]
    entries: tuple[EntryVerdict, ...]
    seconds: float = 0.0
    lipschitz: dict[int, Fraction] = field(default_factory=dict)

    @property
    def verified(self) -> bool:
        return all(c.ok for c in self.checks) and all(e.verified for e in self.entries)

    def verified_pairs(self) -> dict[int, list[int]]:
        """Cell -> the partitions whose networks verified."""
        pairs: dict[int, list[int]] = {}
        for entry in self.entries:
            if entry.verified:
                pairs.setdefault(entry.q, []).append(entry.P)
        return pairs

    def failures(self) -> list[str]:
        out = [f"{c.name}: {c.reason}" for c in self.checks if not c.ok]
        return out + [f"entry (q={e.q}, P={e.P}): {e.reason}" for e in self.entries
                      if not e.verified]


def _global_checks(doc: dict[str, Any], lib: LibraryData, spec: SpecData) -> Iterator[Check]:
    yield Check("library hash", doc["library_sha256"] == lib.sha256,
                f"certificate says {doc['library_sha256']}, the library is {lib.sha256}")
    yield Check("spec hash", doc["spec_sha256"] == spec.sha256,
                f"certificate says {doc['spec_sha256']}, the spec is {spec.sha256}")
    same = (lib.state_grid == spec.state_grid and lib.controller_grid == spec.controller_grid)
    yield Check("grids", same, "the library's grids differ from the spec's")
    problems = aligned_problems(spec.state_grid, spec.formula, spec.propositions)
    yield Check("labelling soundness", not problems, "; ".join(problems) or "sound")


def _coverage_check(doc: dict[str, Any], lib: LibraryData) -> Check:
    pairs = [(int(e["q"]), int(e["P"])) for e in lib.manifest["entries"]]
    claimed = [(e.get("q"), e.get("P")) for e in doc["entries"] if isinstance(e, dict)]
    missing = sorted(set(pairs) - set(claimed))
    extra = sorted(set(claimed) - set(pairs))
    duplicated = sorted({c for c in claimed if claimed.count(c) > 1})
    ok = not (missing or extra or duplicated) and len(claimed) == len(doc["entries"])
    reason = (f"missing entries {missing[:5]}, entries for networks not in the library "
              f"{extra[:5]}, duplicated {duplicated[:5]}")
    return Check("one entry per library network", ok, reason if not ok else "complete")


def _fraction_box(lo: list[float], hi: list[float]) -> Box:
    return Box([Fraction(v) for v in lo], [Fraction(v) for v in hi])


def _job(args: tuple[Any, ...]) -> EntryVerdict:
    entry, layers, q, p, m, n, use_z3 = args
    return check_entry(entry, layers, q, p, m, n, use_z3)


def _entry_jobs(doc: dict[str, Any], lib: LibraryData, use_z3: bool) -> list[tuple[Any, ...]]:
    index = {(int(e["q"]), int(e["P"])): i for i, e in enumerate(lib.manifest["entries"])}
    jobs = []
    for entry in doc["entries"]:
        key = (entry.get("q"), entry.get("P")) if isinstance(entry, dict) else None
        if key not in index:
            continue
        q, p = key
        layers = [(np.asarray(w), np.asarray(b)) for w, b in lib.layers(index[key])]
        qbox = _fraction_box(*lib.state_grid.box(q))
        pbox = _fraction_box(*lib.controller_grid.box(p))
        jobs.append((entry, layers, qbox, pbox, lib.m, lib.n, use_z3))
    return jobs


def check_certificate(certificate: str | Path, library: str | Path, spec: str | Path,
                      workers: int = 1, use_z3: bool = False) -> Report:
    """Re-verify every claim of ``certificate`` exactly.  Raises ``InputProblem`` only for
    inputs that cannot be read; every failed claim is reported, not raised.  ``use_z3``
    also runs z3 on entries that carry a split-tree proof (a cross-check)."""
    start = time.perf_counter()
    doc, cert_sha = read_certificate(Path(certificate))
    lib, sp = read_library(Path(library)), read_spec(Path(spec))
    checks = (*_global_checks(doc, lib, sp), _coverage_check(doc, lib))
    jobs = _entry_jobs(doc, lib, use_z3)
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            verdicts = list(pool.map(_job, jobs, chunksize=max(1, len(jobs) // (8 * workers))))
    else:
        verdicts = [_job(job) for job in jobs]
    lipschitz: dict[int, Fraction] = {}
    for entry, verdict in zip((j[0] for j in jobs), verdicts, strict=True):
        if verdict.verified:
            value = Fraction(*(int(v) for v in entry["lipschitz"].split("/")))
            lipschitz[verdict.q] = max(lipschitz.get(verdict.q, Fraction(0)), value)
    return Report(cert_sha, checks, tuple(verdicts), time.perf_counter() - start, lipschitz)
