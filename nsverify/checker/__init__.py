"""The trusted base: re-verifies certificates in exact arithmetic.

It imports only the standard library, numpy (to hold loaded arrays), safetensors, z3
and ``nsverify.artifacts`` (canonical JSON), never the code that produced a
certificate.  Start reading at :mod:`nsverify.checker.entries`, which lists the claims
and checks each with one short function.
"""

from nsverify.checker.entries import EntryVerdict
from nsverify.checker.inputs import InputProblem
from nsverify.checker.report import Check, Report, check_certificate

__all__ = ["Check", "EntryVerdict", "InputProblem", "Report", "check_certificate"]
