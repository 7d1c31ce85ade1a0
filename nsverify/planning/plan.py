"""Signed plans (DESIGN §8): build the payload, sign it, and verify it.

``verify_plan`` checks, in this order: the DSSE signature, the payload type, the payload
format, every array's sha256, and then the spec, library and certificate hashes when
those artifacts are given.  The first failure raises a PlanError naming the check.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsverify import __version__
from nsverify.artifacts import (
    canonical_json,
    decode_array,
    encode_array,
    open_envelope,
    sha256_hex,
    sign,
    write_atomic,
)
from nsverify.errors import PlanError
from nsverify.logic import DFA
from nsverify.planning.dp import DPResult

__all__ = ["PAYLOAD_TYPE", "PLAN_FORMAT", "Plan", "build_payload", "read_envelope",
           "verify_plan", "write_plan"]

PAYLOAD_TYPE = "application/vnd.nsverify.plan+json"
PLAN_FORMAT = "nsverify-plan/1"


@dataclass(frozen=True, eq=False)
class Plan:
    """A verified plan's content."""

    spec_sha256: str
    library_sha256: str
    certificate_sha256: str
    propositions: tuple[str, ...]
    letters: tuple[frozenset[str], ...]
    initial: int
    accepting: frozenset[int]
    delta: np.ndarray  # [Z, A]
    labels: np.ndarray  # [N]
    horizon: int
    policy: np.ndarray  # [H, N, Z]
    values: np.ndarray  # [N, Z]
    bound: dict[str, Any]

    def start_states(self, cells: np.ndarray) -> np.ndarray:
        """The DFA states ``δ(s0, L̂(q0))`` of runs that start in ``cells``."""
        return self.delta[self.initial, self.labels[cells]]  # type: ignore[no-any-return]

    def start_values(self, cells: np.ndarray) -> np.ndarray:
        """The planned probabilities ``V̂_0(q0, δ(s0, L̂(q0)))`` of ``cells``."""
        return self.values[cells, self.start_states(cells)]  # type: ignore[no-any-return]


def build_payload(dfa: DFA, labels: np.ndarray, horizon: int, result: DPResult,
                  hashes: dict[str, str], bound: dict[str, Any],
                  options: dict[str, Any]) -> bytes:
    doc = {
        "format": PLAN_FORMAT, **hashes,
        "dfa": {"propositions": list(dfa.propositions),
                "letters": [sorted(letter) for letter in dfa.letters],
                "initial": dfa.initial, "accepting": sorted(dfa.accepting),
                "delta": [list(row) for row in dfa.delta]},
        "labels": encode_array(np.asarray(labels, dtype=np.int32)),
        "horizon": horizon,
        "policy": encode_array(result.policy.astype(np.int32)),
        "values": encode_array(result.values.astype(np.float64)),
        "bound": bound, "producer": {"version": __version__, "options": options},
    }
    return canonical_json(doc)


def write_plan(path: str | Path, payload: bytes, signer: Any) -> None:
    write_atomic(path, canonical_json(sign(payload, PAYLOAD_TYPE, signer)))


def read_envelope(path: str | Path) -> Any:
    try:
        return json.loads(Path(path).read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        from nsverify.errors import InputError

        raise InputError(f"cannot read the plan {path}: {exc}") from None


def _payload_doc(payload: bytes) -> dict[str, Any]:
    try:
        doc = json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise PlanError("payload check failed: the signed payload is not JSON") from None
    if not isinstance(doc, dict) or doc.get("format") != PLAN_FORMAT:
        raise PlanError(f"payload check failed: format is not {PLAN_FORMAT!r}")
    return doc


def _plan(doc: dict[str, Any]) -> Plan:
    try:
        dfa = doc["dfa"]
        plan = Plan(
            doc["spec_sha256"], doc["library_sha256"], doc["certificate_sha256"],
            tuple(dfa["propositions"]), tuple(frozenset(x) for x in dfa["letters"]),
            int(dfa["initial"]), frozenset(int(s) for s in dfa["accepting"]),
            np.asarray(dfa["delta"], dtype=np.int64), decode_array(doc["labels"], "labels"),
            int(doc["horizon"]), decode_array(doc["policy"], "policy"),
            decode_array(doc["values"], "values"), dict(doc.get("bound") or {}))
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanError(f"payload check failed: missing or malformed field ({exc})") from None
    n, z = plan.values.shape
    if plan.policy.shape != (plan.horizon, n, z) or plan.labels.shape != (n,):
        raise PlanError("payload check failed: policy, values and labels shapes disagree")
    return plan


def _hash_checks(plan: Plan, spec: str | Path | None, library: str | Path | None,
                 certificate: str | Path | None) -> None:
    from nsverify.nn import load_library

    if spec is not None and sha256_hex(Path(spec).read_bytes()) != plan.spec_sha256:
        raise PlanError(f"spec hash check failed: {spec} is not the spec the plan was made for")
    if library is not None and load_library(library).sha256 != plan.library_sha256:
        raise PlanError(f"library hash check failed: {library} is not the plan's library")
    if certificate is not None and sha256_hex(Path(certificate).read_bytes()) != \
            plan.certificate_sha256:
        raise PlanError(f"certificate hash check failed: {certificate} is not the plan's "
                        "certificate")


def verify_plan(envelope: Any, public_key: Any, spec: str | Path | None = None,
                library: str | Path | None = None,
                certificate: str | Path | None = None) -> Plan:
    """Verify a plan envelope; return its content or raise PlanError."""
    plan = _plan(_payload_doc(open_envelope(envelope, public_key, PAYLOAD_TYPE)))
    _hash_checks(plan, spec, library, certificate)
    return plan
