"""Node layouts on the chart, derived from ``maps.grid.OccupancyGrid``'s one frame.

The chart's cell-centre fields (the clearance, a current sampled on the chart) are tables
whose node (i, j) sits at x = x0 + i dx (north, ascending), y = y0 + j dy (east). Every
backend that interpolates them (the evaluator through the grid and field objects, the
Taichi kernel, the CasADi interpolants) takes the layout from here, and here it comes from
``OccupancyGrid.rc_to_xy`` rather than being re-derived from the pixel size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NodeAxes:
    """Node i along x at ``x0 + i dx`` (i < nx), node j along y at ``y0 + j dy`` (j < ny);
    metres in the chart frame (NED, SW origin)."""

    x0: float
    dx: float
    nx: int
    y0: float
    dy: float
    ny: int


def cell_centre_axes(grid) -> NodeAxes:
    """The chart's cell centres as nodes, rows ascending north: the layout of
    ``grid.clearance_north_up`` (node (i, j) is pixel (H - 1 - i, j))."""
    H, W = grid.shape
    sw = grid.rc_to_xy(np.array([H - 1, 0]))  # the south-west cell's centre
    res = float(grid.meters_per_pixel)  # the cell pitch, along both axes
    return NodeAxes(float(sw[0]), res, int(H), float(sw[1]), res, int(W))
