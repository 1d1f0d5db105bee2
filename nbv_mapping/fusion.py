"""Integration of depth frames into a :class:`VoxelGrid` with OctoMap's sensor model.

OctoMap's ``insertPointCloud`` casts a ray from the sensor to every return: the voxels the ray
crosses get a miss, the voxel holding the return a hit (a hit wins when a voxel is both, each
voxel is updated at most once per scan), and a ray longer than ``maxrange`` clears space up to
that range only. Casting 400,000 rays of ~100 voxels each costs hundreds of milliseconds, so
this module computes the same two sets differently (the method was chosen by the agreement and
speed figures of ``nbv bench mapping``):

1. *Hits* (exact): each return within ``max_range`` is back-projected and its voxel hit; the
   no-return ends of each pixel row are skipped in blocks of 16 pixels.
2. *Misses* (projective): each voxel centre is projected into the image. A voxel is crossed by
   some ray in front of its return when a return somewhere in the voxel's footprint (the image
   of the voxel at its depth) lies behind the voxel's centre. The deepest return of the
   footprint is read from a small per-frame pyramid of dilated depth images (one lookup per
   voxel), at the level whose window matches the footprint's size. Voxels whose footprint only
   grazes the image (centre outside, footprint partly inside) count as seen, as the rays at
   the image border cross them. Each row of voxels is clipped to its seen interval and to the
   box of image tiles with a return nearby (beyond it no voxel can be missed), so the frame's
   no-return areas (sky above the table) cost nothing.

Depth values of 0, NaN or +-inf are no return and change nothing (REP 117 / REP 118). Updates
are float32 additions clamped to the model's bounds, the arithmetic OctoMap's nodes use, so a
voxel updated identically ends with the identical value.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.fusion_kernels import (
    Pyramid,
    Rays,
    Sensing,
    Target,
    frame_transforms,
    fuse_frame,
    world_points,
)
from nbv_mapping.fusion_misses import PAD
from nbv_mapping.grid import VoxelGrid

# Levels of the dilated-depth pyramid: level k holds, per tile of 2^k x 2^k pixels, the deepest
# return of the 3 x 3 tiles around it (a window reaching 2^k to 2^(k+1) pixels from a point).
_LEVELS = 4
# A voxel reads level k when its footprint half-width is at least _TAU * 2^(k-1) pixels.
_TAU = 2.5


@dataclass(frozen=True)
class FusionStats:
    """What one frame did to the grid.

    Attributes:
        valid_pixels: pixels with a return (finite, > 0).
        hits: voxels that received a hit.
        misses: voxels that received a miss.
        changed: voxels whose log-odds value changed (a voxel at a clamping bound may take an
            update and stay the same).
    """

    valid_pixels: int
    hits: int
    misses: int
    changed: int


# ---- the integrator ------------------------------------------------------------------------
class DepthIntegrator:
    """Fuses depth frames into grids; holds the per-frame scratch (hit stamps, depth pyramid).

    One integrator serves grids of any geometry and images of any size (the scratch is
    reallocated when they change) but is not thread-safe: callers that fuse from several
    threads hold one lock around ``integrate``. The kernels are single-threaded (one frame
    takes a few milliseconds; parallel ones compiled twice as slowly for little gain).

    Args:
        max_range: [m] returns farther than this clear space up to this range and mark no hit;
            <= 0 means unlimited.
        miss_margin: [m] a voxel is missed when the deepest return of its footprint lies more
            than this behind its centre (default 0).
        footprint: half-width of a voxel's footprint, as a fraction of the voxel edge
            (default 0.7, between the inscribed and the circumscribed sphere of the cube).
    """

    def __init__(self, max_range: float = -1.0, miss_margin: float = 0.0,
                 footprint: float = 0.7) -> None:
        max_range = float(max_range)
        if not math.isfinite(max_range):
            raise ValueError(f'max_range must be finite (<= 0: unlimited), got {max_range!r}')
        if not math.isfinite(float(miss_margin)):
            raise ValueError(f'miss_margin must be finite, got {miss_margin!r}')
        if not (0.0 < float(footprint) <= 2.0):
            raise ValueError(f'footprint must lie in (0, 2] voxel edges, got {footprint!r}')
        self.max_range = max_range
        self.miss_margin = float(miss_margin)
        self.footprint = float(footprint)
        self._stamps = np.zeros(0, dtype=np.uint8)
        self._stamp = 0
        self._image_key: tuple | None = None
        self._G = np.eye(4, dtype=np.float32)
        self._A = np.eye(4)
        self._sensing_key = None
        self._sensing: Sensing | None = None
        self._rays: Rays | None = None         # per intrinsics (see _prepare_image)
        self._pyramid: Pyramid | None = None

    def _sensing_for(self, sm, res: float) -> Sensing:
        """The kernels' :class:`Sensing` of a sensor model and resolution, kept for the next
        frame (the integrator's own settings are fixed at construction).
        """
        key = (sm, res)   # (compared item by item, identity first: cheap for the same grid)
        if key != self._sensing_key:
            # A product, not ** 2: a range past 1.3e154 m squares to inf (unlimited), where
            # float ** would raise OverflowError.
            limit = self.max_range * self.max_range if self.max_range > 0 else np.inf
            self._sensing = Sensing(*(np.float32(v) for v in (sm.l_hit, sm.l_max, sm.l_miss,
                                                              sm.l_min)),
                                    np.float32(min(limit, 3.0e38)), limit, self.miss_margin,
                                    self.footprint * res)
            self._sensing_key = key
        return self._sensing

    def _next_stamp(self, num_voxels: int) -> int:
        # One byte per voxel (plus a spare slot for pixels without a hit) keeps the scratch in
        # cache; a stamp value is reused only after the array was cleared.
        if self._stamps.size != num_voxels + 1:
            self._stamps = np.zeros(num_voxels + 1, dtype=np.uint8)
            self._stamp = 0
        self._stamp += 1
        if self._stamp > 255:
            self._stamps.fill(0)
            self._stamp = 1
        return self._stamp

    def _prepare_image(self, intrinsics: CameraIntrinsics, foot: float) -> None:
        key = (intrinsics, foot)
        if self._image_key == key:
            return
        width, height = intrinsics.width, intrinsics.height
        widths, heights = [width], [height]
        for _ in range(_LEVELS):
            widths.append((widths[-1] + 1) // 2)
            heights.append((heights[-1] + 1) // 2)
        sizes = [w * h for w, h in zip(widths, heights)]
        offsets = np.cumsum([0] + sizes[:-1])
        if sum(sizes) >= 2**24:
            raise ValueError(f'images of {width}x{height} pixels exceed the 2^24 - 1 supported')
        # Level k is read where the footprint half-width fx * foot / z >= _TAU * 2^(k-1) px,
        # i.e. up to depth z_k (level 0 everywhere else).
        levels = np.zeros((_LEVELS + 1, 4), dtype=np.float32)
        for k in range(_LEVELS + 1):
            z_k = intrinsics.fx * foot / (_TAU * 2.0 ** (k - 1)) if k else 0.0
            levels[k] = (offsets[k], widths[k], 2.0 ** -k, z_k)
        self._pyramid = Pyramid(
            lookup=np.zeros(sum(sizes), dtype=np.float32), offsets=offsets.astype(np.int64),
            widths=np.array(widths, dtype=np.int64), heights=np.array(heights, dtype=np.int64),
            coarse=np.zeros(sum(sizes[1:]), dtype=np.float32),
            coarse_offsets=np.cumsum([0, 0] + sizes[1:-1]).astype(np.int64),
            row=np.zeros(width, dtype=np.float32), levels=levels,
            # Runs of the miss pass are computed in whole blocks (fusion_misses.PAD), so iota
            # reaches a block past the longest row.
            iota=np.arange(self._iota_limit + PAD, dtype=np.float32))
        a_cols, b_rows = _pixel_rays(intrinsics)
        self._rays = Rays(a_cols, a_cols * a_cols, b_rows, float(intrinsics.fx),
                          float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy))
        self._image_key = key

    def integrate(self, grid: VoxelGrid, depth: np.ndarray, intrinsics: CameraIntrinsics,
                  T_world_cam: np.ndarray) -> FusionStats:
        """Fuse one frame into ``grid`` in place.

        Args:
            grid: the map; ``revision`` and ``frames_fused`` increase by one when (and only
                when) some log-odds value changed.
            depth: (H, W) float32 [m] z-depth along the optical axis; 0, NaN, +-inf = no
                return. (H, W) must equal (intrinsics.height, intrinsics.width).
            intrinsics: the pinhole model of ``depth``.
            T_world_cam: (4, 4) float64 pose of the optical frame in ``world``.

        Raises ValueError for a depth array of the wrong shape or with negative finite depth,
        or a pose that is not a finite rigid transform; the grid is then unchanged.
        """
        depth = check_depth(depth, intrinsics, negative=False)  # the hit pass checks the sign
        T = _pose_array(T_world_cam)
        nx, ny, nz = grid.size
        # Voxel indices are int32, and those within a z-slab float32 (see fusion_hits).
        if (grid.num_voxels >= 2**31 - 1 or nx * ny >= 2**24
                or max(nx, ny, nz) > self._iota_limit):
            raise ValueError(f'grid of {grid.size} voxels is larger than supported')
        res = grid.resolution
        # The pose's check, optical frame -> grid coordinates (G) and world -> optical frame
        # (A), in one compiled call.
        _raise_for_pose(frame_transforms(T, grid.origin, res, self._G, self._A))
        sensing = self._sensing_for(grid.sensor_model, res)
        self._prepare_image(intrinsics, sensing.foot)
        stamp = np.uint8(self._next_stamp(grid.num_voxels))
        target = Target(grid.log_odds, grid.origin, res, self._stamps, stamp)
        valid, hits, misses, changed, negative = fuse_frame(
            depth, self._G, self._A, target, self._rays, self._pyramid, sensing)
        if negative:
            # Refused before anything changed: only the scratch stamps were written.
            raise ValueError(f'depth holds {negative} negative finite values; no return is 0, '
                             'NaN or +-inf')
        if valid == 0:
            return FusionStats(0, 0, 0, 0)
        if changed:
            grid.revision += 1
            grid.frames_fused += 1
        return FusionStats(int(valid), int(hits), int(misses), int(changed))

    def scratch_bytes(self) -> int:
        """Bytes of the per-frame scratch: hit stamps, transforms, pixel rays, pyramid."""
        arrays = [*vars(self).values(), *(self._rays or ()), *(self._pyramid or ())]
        return sum(a.nbytes for a in arrays if isinstance(a, np.ndarray))

    # Row buffers of the miss pass are indexed by iota: a grid edge beyond it is refused.
    _iota_limit = 1 << 16

    def warm_up(self) -> None:
        """Compile (or load from the cache) every kernel on a tiny frame."""
        from nbv_mapping.camera import CameraIntrinsics as Intrinsics
        from nbv_mapping.geometry import look_at

        intrinsics = Intrinsics(8, 6, 4.0, 4.0, 3.5, 2.5)
        grid = VoxelGrid(np.zeros(3), (4, 4, 4), 0.25)
        depth = np.full((6, 8), 1.5, dtype=np.float32)
        DepthIntegrator(self.max_range).integrate(grid, depth, intrinsics,
                                                  look_at([0.5, 0.5, 2.5], [0.5, 0.5, 0.0]))
        depth_to_points(depth, intrinsics, np.eye(4))


def integrate_depth(grid: VoxelGrid, depth: np.ndarray, intrinsics: CameraIntrinsics,
                    T_world_cam: np.ndarray, max_range: float = -1.0) -> FusionStats:
    """Fuse one frame with a throw-away :class:`DepthIntegrator` (see its ``integrate``)."""
    return DepthIntegrator(max_range).integrate(grid, depth, intrinsics, T_world_cam)


def check_depth(depth: np.ndarray, intrinsics: CameraIntrinsics, negative: bool = True
                ) -> np.ndarray:
    """(H, W) float32 C-contiguous depth [m], or ValueError saying what is wrong (with
    ``negative``, also for negative finite depths).
    """
    arr = np.asarray(depth)
    if arr.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f'depth must have shape (height, width) = '
                         f'({intrinsics.height}, {intrinsics.width}), got {arr.shape}')
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f'depth must be floating point metres, got dtype {arr.dtype}')
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    # A negative finite depth is no sensor's output: refuse it rather than guess its meaning.
    if negative and np.any(arr < 0) and np.any(np.isfinite(arr) & (arr < 0)):
        raise ValueError('depth holds negative finite values; no return is 0, NaN or +-inf')
    return arr


def check_pose(T_world_cam: np.ndarray) -> np.ndarray:
    """(4, 4) float64 C-contiguous rigid transform, or ValueError."""
    T = _pose_array(T_world_cam)
    _raise_for_pose(frame_transforms(T, np.zeros(3), 1.0, np.empty((4, 4), np.float32),
                                     np.empty((4, 4))))
    return T


def _pose_array(T_world_cam: np.ndarray) -> np.ndarray:
    """(4, 4) float64 C-contiguous, or ValueError (the rest is frame_transforms' check)."""
    T = np.ascontiguousarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f'T_world_cam must be a finite (4, 4) matrix, got shape {T.shape}')
    return T


def _raise_for_pose(status: int) -> None:
    """ValueError for a nonzero status of fusion_kernels.frame_transforms."""
    if status == 1:
        raise ValueError('T_world_cam must be a finite (4, 4) matrix, got shape (4, 4)')
    if status:
        raise ValueError('T_world_cam must be a rigid transform (orthonormal rotation, '
                         'last row 0 0 0 1)')


def _pixel_rays(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """float32 (u - cx) / fx per column and (v - cy) / fy per row."""
    a = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
    b = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
    return a.astype(np.float32), b.astype(np.float32)


def depth_to_points(depth: np.ndarray, intrinsics: CameraIntrinsics,
                    T_world_cam: np.ndarray | None = None) -> np.ndarray:
    """Back-project the returns of a depth frame.

    Args:
        depth: (H, W) float [m]; 0, NaN, +-inf = no return (skipped).
        intrinsics: the pinhole model of ``depth``.
        T_world_cam: (4, 4) pose of the optical frame; None gives optical-frame points.

    Returns:
        (N, 3) float64 points [m] in ``world`` (or the optical frame), row-major pixel order,
        computed in float32 like the fusion's (OctoMap stores float32 points too).
    """
    depth = check_depth(depth, intrinsics)
    T = np.eye(4) if T_world_cam is None else check_pose(T_world_cam)
    a_cols, b_rows = _pixel_rays(intrinsics)
    out = np.empty(depth.shape + (3,), dtype=np.float32)
    world_points(depth, a_cols, b_rows, T.astype(np.float32), out)
    valid = np.isfinite(depth) & (depth > 0)
    return out[valid].astype(np.float64)
