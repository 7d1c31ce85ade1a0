"""``nsverify check-certificate``: the independent exact check of a certificate."""

from __future__ import annotations

import contextlib
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

from nsverify.checker import InputProblem, Report, check_certificate
from nsverify.errors import CertificateError, UsageError
from nsverify.parallel import ordered_map

__all__ = ["report_table", "run_check_certificate", "verified_report"]


def _pool_map(workers: int) -> Any:
    """A mapper for the checker's entry jobs: in order, over ``workers`` processes that
    stop at once on Ctrl-C."""
    def mapper(function: Any, jobs: list[Any]) -> list[Any]:
        with contextlib.closing(ordered_map(function, jobs, workers)) as results:
            return list(results)
    return mapper


def verified_report(certificate: str, library: str, spec: str | None, workers: int,
                    use_z3: bool = False) -> Report:
    """Run the checker; unreadable input becomes a CertificateError (exit status 2)."""
    if workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}")
    try:
        return check_certificate(certificate, library, spec, use_z3, _pool_map(workers))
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
                          use_z3: bool = False) -> int:
    console = Console()
    report = verified_report(certificate, library, spec, workers, use_z3)
    console.print(report_table(report))
    if report.verified:
        console.print("[green]VERIFIED[/green]: every claim of the certificate holds exactly.")
        return 0
    failures = report.failures()
    for line in failures[:30]:
        console.print(Text.assemble(("rejected ", "red"), line), highlight=False)
    if len(failures) > 30:
        console.print(f"... and {len(failures) - 30} more")
    return 1
