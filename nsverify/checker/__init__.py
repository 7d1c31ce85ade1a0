"""The trusted base: re-verifies certificates (and plan labels) in exact arithmetic.

It imports only the standard library, numpy (to hold loaded arrays), z3 and
``nsverify.artifacts`` (canonical JSON and the strict JSON/TOML readers), never the
code that produced a certificate; it parses the safetensors container itself.  Start
reading at :mod:`nsverify.checker.entries`, which lists the claims and checks each with
one short function; :mod:`nsverify.checker.inputs` applies every structural rule of the
three input formats.
"""

from nsverify.checker.entries import EntryVerdict
from nsverify.checker.inputs import InputProblem
from nsverify.checker.report import Check, Report, check_certificate

__all__ = ["Check", "EntryVerdict", "InputProblem", "Report", "check_certificate"]
