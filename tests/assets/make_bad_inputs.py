"""Regenerate the corrupt-input corpus: python tests/assets/make_bad_inputs.py

Writes the files of ``bad_inputs/`` (see its README.md) and the generated members of
``bad_specs/`` (deeply nested, huge grids, a 5000-digit integer).  Each bad spec starts
with ``# expect: <fragment of the message>``, as the hand-written ones do.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

HERE = Path(__file__).parent
TOY = HERE.parents[1] / "specs" / "toy_t1.toml"
DEPTH = 10_000  # far beyond the readers' limit and Python's recursion limit


def _uncommented(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.startswith("#")).strip()


def _spec(expect: str, text: str) -> str:
    return f"# expect: {expect}\n{_uncommented(text)}\n"


def _bad_specs(toy: str) -> dict[str, str]:
    cells = re.compile(r"^cells = \[3, 2\]$", re.M)
    return {
        "deeply_nested.toml": _spec("nested deeper than",
                                    toy + "\nextra = " + "[" * DEPTH + "]" * DEPTH + "\n"),
        "huge_grid.toml": _spec("needs about",
                                cells.sub("cells = [3000000000, 2000000000]", toy)),
        "huge_integer.toml": _spec("4300 digits", cells.sub(f"cells = [{'7' * 5000}, 2]", toy)),
    }


def _certificate_edits() -> list[dict[str, object]]:
    """One defect each, applied by the test to a freshly made, valid certificate: JSON
    values of the wrong type for ``q``/``P`` and rationals too long to convert."""
    long = "1" * 4400
    edits: list[tuple[str, list[object], object]] = [
        ("q_float", ["entries", 0, "q"], 0.0),
        ("q_list", ["entries", 0, "q"], [0]),
        ("q_true", ["entries", 0, "q"], True),
        ("q_string", ["entries", 0, "q"], "0"),
        ("P_true", ["entries", 0, "P"], True),
        ("long_lipschitz", ["entries", 0, "lipschitz"], f"{long}/1"),
        ("long_witness", ["entries", 0, "regions", 0, "witness", 0], f"1/{long}"),
        ("entries_not_list", ["entries"], {"q": 0}),
    ]
    return [{"name": name, "path": path, "value": value} for name, path, value in edits]


def _bad_inputs(toy: str) -> dict[str, str]:
    big_controller = toy.replace("cells = [[1, 1, 2], [1, 1, 1]]",
                                 "cells = [[1, 1, 2000000], [1, 1, 1000000]]")
    assert big_controller != toy
    envelope = {"payload": 7, "payloadType": "application/vnd.nsverify.plan+json",
                "signatures": {}}
    return {
        "certificate_edits.json": "[\n" + ",\n".join(map(json.dumps, _certificate_edits()))
                                  + "\n]\n",
        "deep.json": "[" * DEPTH + "]" * DEPTH + "\n",
        "list.json": "[]\n",
        "envelope_fields.json": json.dumps(envelope) + "\n",
        "huge_model.toml": "# toy_t1 with 6 cells x 2e12 partitions: the labelling fits, the "
                           "MDP's rows and a full library do not\n"
                           f"{_uncommented(big_controller)}\n",
    }


def main() -> None:
    toy = TOY.read_text()
    for name, text in _bad_specs(toy).items():
        (HERE / "bad_specs" / name).write_text(text)
    for name, text in _bad_inputs(toy).items():
        (HERE / "bad_inputs" / name).write_text(text)


if __name__ == "__main__":
    main()
