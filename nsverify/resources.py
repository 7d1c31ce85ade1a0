"""Memory estimates: refuse work that cannot fit before starting it.

A grid of ``[3000000000, 2000000000]`` cells is a valid TOML integer list, but no
machine can hold its labelling.  Each stage that allocates arrays sized by the input
estimates their bytes first (the large arrays it allocates and their temporaries,
rounded up; Python objects at a fixed overhead) and calls :func:`require`, which
raises :class:`~nsverify.errors.ResourceError` with the estimate and the memory
available, instead of letting the kernel kill the process half way.

All counts are Python integers, so the products cannot overflow.

>>> labelling_bytes((10, 10), (2, 30), 2)
7248
>>> format_bytes(3 * 2**40)
'3.0 TiB'
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Sequence
from pathlib import Path

from nsverify.errors import InputError, ResourceError

__all__ = ["available_bytes", "dp_bytes", "format_bytes", "labelling_bytes",
           "library_bytes", "mdp_bytes", "require"]

_UNITS = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")


def format_bytes(count: int) -> str:
    """``count`` bytes in binary units, one decimal."""
    value, unit = float(count), 0
    while value >= 1024 and unit < len(_UNITS) - 1:
        value, unit = value / 1024, unit + 1
    return f"{count} B" if unit == 0 else f"{value:.1f} {_UNITS[unit]}"


def _meminfo_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text("ascii").splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_available() -> int | None:
    """What the cgroup v2 memory limit still allows (None without a limit)."""
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text("ascii").strip()
        used = Path("/sys/fs/cgroup/memory.current").read_text("ascii").strip()
        return None if limit == "max" else max(int(limit) - int(used), 0)
    except (OSError, ValueError):
        return None


def available_bytes() -> int:
    """Memory this process may still use: MemAvailable, capped by a cgroup limit."""
    found = [v for v in (_meminfo_available(), _cgroup_available()) if v is not None]
    if found:
        return min(found)
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return 2**63  # no way to tell: do not refuse


def require(need: int, what: str, hint: str,
            error: type[InputError] = ResourceError) -> None:
    """Raise ``error`` (a ResourceError unless told) if ``need`` bytes exceed the memory
    available; the message gives both."""
    have = available_bytes()
    if need > have:
        raise error(f"{what} needs about {format_bytes(need)} of memory, but only "
                            f"{format_bytes(have)} is available (MemAvailable)", hint=hint)


def labelling_bytes(state_cells: Sequence[int], controller_cells: Sequence[int],
                    propositions: int) -> int:
    """Loading a spec: the grids' edges, and per cell the labelling's masks, letter codes
    and the sort behind ``np.unique`` (about 64 bytes, plus 2 per proposition)."""
    cells = math.prod(state_cells)
    edges = 8 * (sum(state_cells) + sum(controller_cells) + len(state_cells)
                 + len(controller_cells))
    return edges + cells * (64 + 2 * propositions)


def mdp_bytes(n: int, cells: int, partitions: int, rows: int, per_row: int,
              chunk: int) -> int:
    """``build_mdp`` in ``n`` dimensions: the per-row arrays over all ``cells *
    partitions`` rows (counts, lost, outside, indptr, available), the centres, and
    ``per_row`` stored entries (data, column, and their copies while assembling) for
    each of the ``rows`` requested rows, built ``chunk`` rows at a time."""
    total = cells * partitions
    centres = 32 * n * cells + 32 * (n + 1) * n * partitions
    return 41 * total + 8 * rows + 24 * rows * per_row + centres + 48 * chunk * per_row


def dp_bytes(cells: int, partitions: int, states: int, horizon: int, nnz: int = 0) -> int:
    """``dp_plan``: the policy [H, N, Z] (int32), and per step the products [N·M, Z] and
    the value arrays; with ``nnz`` stored entries, the one-live-state search and the copy
    of the rows it keeps (at most 12 bytes an entry plus the row pointers)."""
    return 4 * horizon * cells * states + 16 * cells * partitions * states + \
        48 * cells * states + 12 * nnz + 8 * cells * partitions


def library_bytes(entries: int, sizes: Sequence[int]) -> int:
    """A random library: every network as arrays, then stacked, serialised and read back
    (four copies of the float64 parameters), plus the manifest's entry records."""
    parameters = sum((a + 1) * b for a, b in itertools.pairwise(sizes))
    return entries * (32 * parameters + 600 + 224 * (len(sizes) - 1))
