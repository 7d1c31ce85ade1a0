"""Boxes, uniform grids (``abs``, ``ct``, periodic axes) and sound labelling."""

from nsverify.geometry.boxes import Box, inside_union, interior_meets
from nsverify.geometry.grid import ControllerGrid, StateGrid, kappa
from nsverify.geometry.labelling import (
    Labelling,
    cells_inside,
    cells_meeting,
    initial_cells,
    label_cells,
    polarities,
)

__all__ = [
    "Box",
    "ControllerGrid",
    "Labelling",
    "StateGrid",
    "cells_inside",
    "cells_meeting",
    "initial_cells",
    "inside_union",
    "interior_meets",
    "kappa",
    "label_cells",
    "polarities",
]
