"""The console every command prints through: no markup parsing, so file paths, spec keys
(``[task].horizon``) and units (``time [ms]``) are printed literally.

Styles are applied with :class:`rich.text.Text` objects, never with markup strings.

>>> import io
>>> out = io.StringIO()
>>> console = make_console(file=out)
>>> console.print("[task].horizon is 0; time [ms]")
>>> out.getvalue()
'[task].horizon is 0; time [ms]\\n'
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.text import Text

__all__ = ["make_console", "styled", "warn"]


def make_console(**options: Any) -> Console:
    """A rich console that prints text literally (``markup=False``, no highlighting)."""
    return Console(markup=False, highlight=False, **options)


def styled(prefix: str, style: str, rest: str) -> Text:
    """``prefix`` in ``style`` followed by ``rest`` printed literally."""
    return Text.assemble((prefix, style), rest)


def warn(console: Console, message: str) -> None:
    """``warning: message`` with the prefix in yellow."""
    console.print(styled("warning: ", "yellow", message))
