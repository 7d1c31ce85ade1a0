"""``nsverify check-certificate``: the independent exact check of a certificate."""

from __future__ import annotations

from typing import Any, Literal

from rich.console import Console
from rich.table import Table
from rich.text import Text

from nsverify import cache
from nsverify.checker import InputProblem, Report, check_certificate
from nsverify.errors import CertificateError, UsageError
from nsverify.parallel import executor
from nsverify.report.console import make_console, styled, warn
from nsverify.report.progress import Reporter

__all__ = ["CacheMode", "remote", "report_table", "run_check_certificate", "verified_report",
           "where_checked"]


CacheMode = Literal["use", "refresh", "off"]


def _run_jobs(function: Any, jobs: list[Any], workers: int, console: Console,
              scheduler: str | None) -> list[Any]:
    """The entry jobs in order over ``workers`` processes (stopping at once on Ctrl-C) or
    on a Dask cluster, with a progress bar."""
    with Reporter(console, "checking entries exactly", len(jobs)) as bar, \
            executor(workers, scheduler) as run:
        return list(run(function, jobs, bar.advance))


def remote(scheduler: str | None) -> bool:
    """Whether the work runs on Dask workers (any ``--scheduler``, ``local:N`` included):
    their verdicts and model rows never enter the trust cache, which records only what
    this process and its own process pool (``--workers``) computed."""
    return scheduler is not None


def where_checked(workers: int, scheduler: str | None) -> str:
    """Where the per-entry exact checks ran, for the verdict line."""
    if scheduler is not None and not scheduler.startswith("local:"):
        return (f"the per-entry checks ran on the Dask workers at {scheduler}, so this "
                "verdict is only as trustworthy as those machines (not recorded as local "
                "trust; a local check-certificate without --scheduler confirms it)")
    if scheduler is not None:
        return (f"the per-entry checks ran on the Dask workers of {scheduler} on this "
                "machine (not recorded as local trust; check-certificate without "
                "--scheduler records it)")
    return "checked in this process" if workers == 1 else \
        f"checked on this machine ({workers} worker processes)"


def _mapper(workers: int, console: Console, mode: CacheMode,
            scheduler: str | None = None) -> Any:
    """Run the checker's entry jobs; with ``mode == "use"`` take the verdicts of an
    earlier check of exactly these jobs from the trust cache instead (nsverify.cache).
    Only checks that ran on this machine are stored."""
    def mapper(function: Any, jobs: list[Any]) -> list[Any]:
        # the jobs' hash names a cache record: needed to look one up, or to store one
        # (never for verdicts computed on Dask workers)
        needed = mode == "use" or (mode == "refresh" and not remote(scheduler))
        name = cache.key(jobs) if needed else None
        cached, note = cache.lookup(name) if name is not None and mode == "use" else (None, None)
        if note:
            warn(console, note)
        if cached is not None and [(v.q, v.P) for v in cached] == \
                [(job[0]["q"], job[0]["P"]) for job in jobs]:
            console.print(f"exact check of the {len(jobs)} entries skipped: this checker "
                          f"version checked exactly these entries on this machine before "
                          f"(cache {cache.cache_dir()}; --no-cache checks again)")
            return cached
        verdicts = _run_jobs(function, jobs, workers, console, scheduler)
        stored = name is not None and not remote(scheduler)
        if stored and (note := cache.store(str(name), verdicts)):
            warn(console, note)
        return verdicts
    return mapper


def verified_report(certificate: str, library: str, spec: str | None, workers: int,
                    use_z3: bool = False, mode: CacheMode = "refresh",
                    console: Console | None = None, scheduler: str | None = None) -> Report:
    """Run the checker; unreadable input becomes a CertificateError (exit status 2).

    ``mode``: ``"use"`` takes the per-entry verdicts of an earlier check of the same
    jobs from the trust cache, ``"refresh"`` always checks and stores the result,
    ``"off"`` checks without touching the cache.  Verdicts computed on remote workers
    (:func:`remote`) are never stored, and are never taken from the cache.  What was
    verified is named by the report (``certificate_sha256``, ``library_sha256``: the
    checker's own read), never by another read of the files.
    """
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    if remote(scheduler) and mode == "use":
        mode = "off"
    mapper = _mapper(workers, console or make_console(stderr=True), mode, scheduler)
    try:
        return check_certificate(certificate, library, spec, use_z3, mapper)
    except InputProblem as exc:
        raise CertificateError(str(exc)) from None


def report_table(report: Report) -> Table:
    table = Table(title="check-certificate (exact, independent of the producer)")
    table.add_column("check")
    table.add_column("result")
    for check in report.checks:
        table.add_row(check.name, "ok" if check.ok else f"FAILED: {check.reason}")
    good = sum(e.verified for e in report.entries)
    table.add_row("entries verified", f"{good} / {len(report.entries)}")
    count = max(len(report.entries), 1)
    table.add_row("time per entry: exact incl. proofs / z3 (ms)",
                  f"{sum(e.seconds_exact for e in report.entries) / count * 1e3:.2f} / "
                  f"{sum(e.seconds_z3 for e in report.entries) / count * 1e3:.2f}")
    table.add_row("wall time (s)", f"{report.seconds:.2f}")
    table.add_row("certificate sha256", report.certificate_sha256)
    return table


def run_check_certificate(certificate: str, library: str, spec: str | None, workers: int,
                          use_z3: bool = False, scheduler: str | None = None) -> int:
    console = make_console()
    report = verified_report(certificate, library, spec, workers, use_z3, console=console,
                             scheduler=scheduler)
    console.print(report_table(report))
    if report.verified:
        where = where_checked(workers, scheduler)
        console.print(styled("VERIFIED", "green",
                             f": every claim of the certificate holds exactly ({where})."))
        return 0
    failures = report.failures()
    for line in failures[:30]:
        console.print(Text.assemble(("rejected ", "red"), line), highlight=False)
    if len(failures) > 30:
        console.print(f"... and {len(failures) - 30} more")
    return 1
