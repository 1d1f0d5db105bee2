"""Figures of a map: entropy (the paper's Eq. 1), surface coverage (Sec. V-B), voxel counts."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbv_mapping.grid import VoxelGrid

# Sec. V-B: a reference point is observed when an occupied voxel lies within 1 cm of it.
COVERAGE_DISTANCE = 0.01


def voxel_entropy(log_odds: np.ndarray) -> np.ndarray:
    """Binary entropy [bits] of each voxel, from its log-odds: H(p) = -p log2 p - (1-p) log2(1-p).

    Computed as ``log2(1 + e^-|l|) + |l| e^-|l| / ((1 + e^-|l|) ln 2)``, which holds for both
    signs of ``l`` and loses no precision when ``p`` is near 0 or 1. Returns float64, same shape.
    """
    a = np.abs(np.asarray(log_odds, dtype=np.float64))
    e = np.exp(-a)
    return np.log2(1.0 + e) + a * e / ((1.0 + e) * np.log(2.0))


def entropy(grid: VoxelGrid) -> float:
    """H(X) = sum over voxels of H(X_v) [bits] (Eq. 1 of the paper); unknown voxels count 1 bit."""
    return float(voxel_entropy(grid.log_odds).sum())


@dataclass(frozen=True)
class VoxelCounts:
    occupied: int
    free: int
    unknown: int

    @property
    def known(self) -> int:
        return self.occupied + self.free


def voxel_counts(grid: VoxelGrid) -> VoxelCounts:
    """Occupied (above the threshold), free (observed, at or below it) and unknown voxels."""
    occupied = int(np.count_nonzero(grid.occupied_mask()))
    unknown = int(np.count_nonzero(grid.unknown_mask()))
    return VoxelCounts(occupied, grid.num_voxels - occupied - unknown, unknown)


def occupied_centres(grid: VoxelGrid) -> np.ndarray:
    """(M, 3) float64 centres [m, world] of the occupied voxels, in flat (VoxelMap) order."""
    iz, iy, ix = np.nonzero(grid.occupied_mask())
    return grid.index_to_center(np.stack([ix, iy, iz], axis=1))


def surface_coverage(grid: VoxelGrid, reference: np.ndarray,
                     distance: float = COVERAGE_DISTANCE) -> float:
    """Fraction of ``reference`` points within ``distance`` [m] of an occupied voxel's centre.

    Args:
        grid: the map.
        reference: (N, 3) points [m, world] of the reference surface (N >= 1).
        distance: the observation radius (Sec. V-B: 0.01 m).

    The nearest-centre test is exact (a k-d tree over the occupied centres; a point exactly at
    ``distance`` counts). Returns 0 when no voxel is occupied.
    """
    pts = np.asarray(reference, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f'reference must be (N >= 1, 3) points, got shape {pts.shape}')
    if not np.all(np.isfinite(pts)):
        raise ValueError('reference points must be finite')
    if not distance >= 0:
        raise ValueError(f'distance must be >= 0, got {distance!r}')
    centres = occupied_centres(grid)
    if centres.shape[0] == 0:
        return 0.0
    from scipy.spatial import cKDTree

    tree = cKDTree(centres)
    # Exact for a closed ball: query with a tiny outward tolerance, then test the distance.
    d, _ = tree.query(pts, k=1, distance_upper_bound=distance * (1 + 1e-9) + 1e-12)
    return float(np.count_nonzero(d <= distance)) / pts.shape[0]
