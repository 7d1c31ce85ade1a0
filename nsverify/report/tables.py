"""Summary tables printed at the end of long commands."""

from __future__ import annotations

from rich.table import Table

__all__ = ["quantity_table"]


def quantity_table(title: str) -> Table:
    """An empty two-column table: a quantity and its (right-aligned) value."""
    table = Table(title=title)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    return table
