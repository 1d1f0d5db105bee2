"""Small analytic depth renders for the mapping tests: boxes ray cast in numpy (no open3d)."""
from __future__ import annotations

import numpy as np

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.geometry import look_at

# Axis-aligned boxes (min corner, max corner) [m, world]: a table slab whose top is 2 mm below
# the grid's floor, and three objects on it; no face lies on a voxel face of a 1 cm grid with
# its origin on the centimetre lattice (a return there would fall on either side by rounding).
TABLE = ((-0.6, -0.6, -0.042), (0.6, 0.6, -0.002))
BOXES = (TABLE,
         ((-0.0537, -0.0412, -0.002), (0.0318, 0.0523, 0.1173)),
         ((0.0614, -0.0887, -0.002), (0.1126, -0.0329, 0.0634)),
         ((-0.1218, 0.0443, -0.002), (-0.0735, 0.1171, 0.0415)))

SMALL_CAMERA = CameraIntrinsics.from_fov(160, 120, 87.0, 58.0)


def render_boxes(intrinsics: CameraIntrinsics, T_world_cam: np.ndarray,
                 boxes=BOXES) -> np.ndarray:
    """(H, W) float32 z-depth [m] of the nearest box along each pixel ray, 0 where none."""
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                     np.ones(u.shape)], axis=-1)              # z = 1: t is the z-depth
    d = rays @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    best = np.full(u.shape, np.inf)
    with np.errstate(divide='ignore', invalid='ignore'):
        for lo, hi in boxes:
            t1 = (np.asarray(lo) - o) / d
            t2 = (np.asarray(hi) - o) / d
            near = np.nanmax(np.minimum(t1, t2), axis=-1)
            far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (far >= near) & (near > 0)
            best = np.where(hit & (near < best), near, best)
    return np.where(np.isfinite(best), best, 0.0).astype(np.float32)


def ring_poses(count: int = 6, radius: float = 0.6, height: float = 0.45) -> list[np.ndarray]:
    """Cameras on a ring around the table centre, looking at it (both sides, like two arms)."""
    out = []
    for i in range(count):
        a = 2 * np.pi * (i + 0.25) / count
        eye = np.array([radius * np.cos(a), radius * np.sin(a), height])
        out.append(look_at(eye, [0.0, 0.0, 0.0]))
    return out
