"""The mutation corpus for the checker: every mutant of a valid certificate (or of its
library) must be rejected, with a reason naming the broken claim.

``python tests/mutants.py OUT`` writes the corpus (one folder per mutant with its
certificate, library and expected reason) for inspection; the tests build it in a
temporary folder.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
import sys
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

from nsverify.artifacts import canonical_json
from nsverify.nn import load_library, save_library
from nsverify.spec import load_task

Doc = dict[str, Any]


def _rational(f: Fraction) -> str:
    return f"{f.numerator}/{f.denominator}"


def _parse(s: str) -> Fraction:
    a, b = s.split("/")
    return Fraction(int(a), int(b))


def _first_multi(doc: Doc) -> Doc:
    return next(e for e in doc["entries"] if len(e["regions"]) >= 2)


def _flip_bit(doc: Doc) -> None:
    region = _first_multi(doc)["regions"][0]
    bits = region["pattern"]
    region["pattern"] = ("1" if bits[0] == "0" else "0") + bits[1:]


def _drop_region(doc: Doc) -> None:
    """Without a proof, so that z3 has to find the uncovered part of q."""
    entry = _first_multi(doc)
    entry["regions"].pop()
    entry.pop("proof", None)


def _drop_region_keep_proof(doc: Doc) -> None:
    _first_multi(doc)["regions"].pop()


def _fix_nodes(node: Any) -> list[Any]:
    out, stack = [], [node]
    while stack:
        n = stack.pop()
        if "fix" in n:
            out.append(n)
            stack.append(n["then"])
        elif "split" in n:
            stack.extend(n["split"])
    return out


def _first_fix(doc: Doc) -> Any:
    for entry in doc["entries"]:
        fixes = [f for f in _fix_nodes(entry.get("proof", {"leaf": ""})) if f["farkas"]]
        if fixes:
            return fixes[0]
    raise AssertionError("no Farkas certificate to mutate")


def _perturb_farkas(doc: Doc) -> None:
    item = _first_fix(doc)["farkas"][0]
    item[1] = _rational(_parse(item[1]) * (1 + Fraction(1, 10**9)))


def _negative_farkas(doc: Doc) -> None:
    item = _first_fix(doc)["farkas"][0]
    item[1] = _rational(-_parse(item[1]))


def _bad_constraint_id(doc: Doc) -> None:
    _first_fix(doc)["farkas"][0][0] = 999


def _bool_constraint_id(doc: Doc) -> None:
    """``true``/``false`` for the box-face ids 1/0: equal in Python, not JSON integers."""
    for entry in doc["entries"]:
        for fix in _fix_nodes(entry.get("proof", {"leaf": ""})):
            for item in fix["farkas"]:
                if item[0] in (0, 1):
                    item[0] = bool(item[0])
                    return
    raise AssertionError("no Farkas multiplier on a box face to mutate")


def _split_as_fix(doc: Doc) -> None:
    """Claim a neuron is constant where the tree split it (with no multipliers)."""
    for entry in doc["entries"]:
        stack = [entry.get("proof", {"leaf": ""})]
        while stack:
            node = stack.pop()
            if "split" in node:
                child = node.pop("split")[0]
                node.update(fix="1", farkas=[], then=child)
                return
            if "fix" in node:
                stack.append(node["then"])
    raise AssertionError("no split to mutate")


def _witness_on_boundary(doc: Doc, task: Any) -> None:
    entry = doc["entries"][0]
    lo, _ = task.state_grid.cell_bounds(entry["q"])
    entry["regions"][0]["witness"][0] = _rational(Fraction(float(lo[0][0])))


def _witness_elsewhere(doc: Doc) -> None:
    entry = _first_multi(doc)
    entry["regions"][0]["witness"] = list(entry["regions"][1]["witness"])


def _perturb_K(doc: Doc) -> None:
    k = doc["entries"][0]["regions"][0]["K"]
    k[0][0] = _rational(_parse(k[0][0]) + Fraction(1, 10**6))


def _K_one_ulp(doc: Doc) -> None:
    k = doc["entries"][0]["regions"][0]["K"]
    value = float(_parse(k[0][0]))
    k[0][0] = _rational(Fraction(math.nextafter(value, math.inf)))


def _lipschitz_small(doc: Doc) -> None:
    """Just below the true max ||K'||_2 (m = 1): r with r² < max ||k'||² by 1e-12."""
    entry = doc["entries"][0]
    n = len(entry["regions"][0]["witness"])
    worst = max(sum(_parse(v) ** 2 for v in region["K"][0][:n]) for region in entry["regions"])
    if worst == 0:  # every K' is 0: any negative bound is below it
        entry["lipschitz"] = "-1/1"
        return
    r = Fraction(math.sqrt(float(worst)))
    while r * r >= worst * (1 - Fraction(1, 10**12)):
        r *= 1 - Fraction(1, 2**45)
    entry["lipschitz"] = _rational(r)


def _status(doc: Doc) -> None:
    doc["entries"][0]["status"] = "violates"
    doc["entries"][0]["reason"] = "mutated"


def _missing_entry(doc: Doc) -> None:
    doc["entries"].pop()


def _duplicate_entry(doc: Doc) -> None:
    doc["entries"].append(copy.deepcopy(doc["entries"][0]))


def _decimal(doc: Doc) -> None:
    doc["entries"][0]["regions"][0]["K"][0][0] = "0.5"


def _short_pattern(doc: Doc) -> None:
    doc["entries"][0]["regions"][0]["pattern"] += "0"


def _library_hash(doc: Doc) -> None:
    doc["library_sha256"] = "0" * 64


def _grids_hash(doc: Doc) -> None:
    doc["grids_sha256"] = "f" * 64


def _q_float(doc: Doc) -> None:
    doc["entries"][0]["q"] = float(doc["entries"][0]["q"])


def _q_list(doc: Doc) -> None:
    doc["entries"][0]["q"] = [doc["entries"][0]["q"]]


def _p_bool(doc: Doc) -> None:
    doc["entries"][0]["P"] = True


def _q_string(doc: Doc) -> None:
    doc["entries"][0]["q"] = str(doc["entries"][0]["q"])


def _unknown_key(doc: Doc) -> None:
    doc["entries"][0]["regoins"] = []


def _huge_rational(doc: Doc) -> None:
    doc["entries"][0]["regions"][0]["K"][0][0] = "1" * 4400 + "/1"


CERT_MUTANTS: dict[str, tuple[Callable[..., None], str]] = {
    "flipped_pattern_bit": (_flip_bit, "pre-activation"),
    "dropped_region": (_drop_region, "do not cover q"),
    "dropped_region_proof_kept": (_drop_region_keep_proof, "is not a claimed region"),
    "perturbed_farkas_multiplier": (_perturb_farkas, "does not prove its sign"),
    "negative_farkas_multiplier": (_negative_farkas, "negative Farkas multiplier"),
    "farkas_unknown_constraint": (_bad_constraint_id, "constraint id 999"),
    "farkas_constraint_id_as_bool": (_bool_constraint_id, "constraint id"),
    "split_claimed_as_fix": (_split_as_fix, "does not prove its sign"),
    "witness_on_cell_boundary": (_witness_on_boundary, "not strictly inside q"),
    "witness_in_another_region": (_witness_elsewhere, "pre-activation"),
    "perturbed_K": (_perturb_K, "the certificate claims"),
    "K_off_by_one_ulp": (_K_one_ulp, "the certificate claims"),
    "lipschitz_too_small": (_lipschitz_small, "lipschitz"),
    "not_certified_status": (_status, "did not certify"),
    "missing_entry": (_missing_entry, "missing entries"),
    "duplicated_entry": (_duplicate_entry, "a certificate has one entry per network"),
    "decimal_rational": (_decimal, "not a rational"),
    "pattern_too_long": (_short_pattern, "pattern must be"),
    "wrong_library_hash": (_library_hash, "library hash"),
    "wrong_grids_hash": (_grids_hash, "grids hash"),
    "q_as_float": (_q_float, ".q: must be a JSON integer"),
    "q_as_list": (_q_list, ".q: must be a JSON integer"),
    "P_as_bool": (_p_bool, ".P: must be a JSON integer"),
    "q_as_string": (_q_string, ".q: must be a JSON integer"),
    "unknown_entry_key": (_unknown_key, "unknown key(s) ['regoins']"),
    "rational_of_4400_digits": (_huge_rational, "more than the 4,000 digits per side"),
}


def weight_ulp_library(library: Path, out: Path, task: Any) -> Path:
    """A copy of the library with one output weight moved by one ulp (hashes updated)."""
    lib = load_library(library)
    nets = [lib.network(i) for i in range(len(lib))]
    w = nets[0].weights[-1].copy()
    w[0, 0] = math.nextafter(float(w[0, 0]), math.inf)
    nets[0] = nets[0].with_output_layer(w, nets[0].biases[-1])
    shutil.rmtree(out, ignore_errors=True)
    save_library(out, task.state_grid, task.controller_grid, lib.entries, nets)
    return out


def build_corpus(cert: Path, library: Path, spec: Path, out: Path) -> list[tuple[str, Path,
                                                                                Path, str]]:
    """Write every mutant; return (name, certificate, library, expected reason)."""
    task = load_task(spec)
    base = json.loads(cert.read_text())
    corpus = []
    for name, (mutate, expected) in CERT_MUTANTS.items():
        doc = copy.deepcopy(base)
        if mutate is _witness_on_boundary:
            mutate(doc, task)
        else:
            mutate(doc)
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "certificate.json").write_bytes(canonical_json(doc))
        corpus.append((name, folder / "certificate.json", library, expected))
    ulp = weight_ulp_library(library, out / "weight_ulp" / "library", task)
    (out / "weight_ulp" / "certificate.json").write_bytes(canonical_json(base))
    corpus.append(("weight_changed_by_one_ulp", out / "weight_ulp" / "certificate.json", ulp,
                   "library hash"))
    rehashed = copy.deepcopy(base)
    rehashed["library_sha256"] = load_library(ulp).sha256
    (out / "weight_ulp" / "rehashed.json").write_bytes(canonical_json(rehashed))
    corpus.append(("weight_one_ulp_rehashed", out / "weight_ulp" / "rehashed.json", ulp,
                   "the certificate claims"))
    return corpus


if __name__ == "__main__":
    cert_path, lib_path, spec_path, out_path = (Path(a) for a in sys.argv[1:5])
    for row in build_corpus(cert_path, lib_path, spec_path, out_path):
        print(*row, sep="\t")
