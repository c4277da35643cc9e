"""The rough ground of `ant_rough`: a heightfield in place of the Ant model's floor plane (tasks/ant/model.py
puts it in). The heights come from a fixed seed, so every process (learner, scorer, a reader of env.py)
builds the same ground."""

from __future__ import annotations

import numpy as np

TERRAIN_SEED = 5
"""Seed of numpy.random.default_rng that draws the heights."""
TERRAIN_HALF_SIZE = 30.0
"""The heightfield covers x, y in [-30, 30] m: an ant at 1.4 m/s for 20 s stays on it."""
TERRAIN_CELLS = 241
"""Grid points per side: 0.25 m between neighbouring points."""
TERRAIN_MAX_HEIGHT = 0.08
"""Metres between the lowest and the highest point of the ground."""
TERRAIN_STEP = 0.02
"""Heights are multiples of this many metres (Isaac Lab's random-uniform terrain quantises the same way)."""


def terrain_heights() -> np.ndarray:
    """Ground height in metres at each grid point, shape (cells, cells), row = y index, column = x index.

    Each point draws one of the levels 0, 0.02, ..., 0.08 m uniformly; MuJoCo interpolates linearly
    between points, so the ground is a field of small slopes of up to ~18 degrees, not of steps.
    """
    rng = np.random.default_rng(TERRAIN_SEED)
    levels = round(TERRAIN_MAX_HEIGHT / TERRAIN_STEP)
    heights = rng.integers(0, levels + 1, size=(TERRAIN_CELLS, TERRAIN_CELLS)) * TERRAIN_STEP
    # Pin the extremes so MuJoCo's normalisation of the elevation data to [0, 1] is exact.
    heights[0, 0], heights[-1, -1] = 0.0, levels * TERRAIN_STEP
    return heights


def height_at(heights: np.ndarray, x: float, y: float) -> float:
    """The ground height under world point (x, y), exactly as MuJoCo's collider sees it: each grid cell is
    two triangles split along the diagonal from its (-x, -y) corner to its (+x, +y) corner."""
    spacing = 2 * TERRAIN_HALF_SIZE / (TERRAIN_CELLS - 1)
    col = min(max((x + TERRAIN_HALF_SIZE) / spacing, 0.0), TERRAIN_CELLS - 1.000001)
    row = min(max((y + TERRAIN_HALF_SIZE) / spacing, 0.0), TERRAIN_CELLS - 1.000001)
    c, r = int(col), int(row)
    fc, fr = col - c, row - r
    z00, z01, z10, z11 = heights[r, c], heights[r, c + 1], heights[r + 1, c], heights[r + 1, c + 1]
    if fc >= fr:
        return float(z00 + (z01 - z00) * fc + (z11 - z01) * fr)
    return float(z00 + (z10 - z00) * fr + (z11 - z10) * fc)
