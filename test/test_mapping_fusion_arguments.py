"""Depth fusion's arguments and scratch, written against mutmut's survivors of ``fusion.py``.

Checked here, with expectations worked out by hand: each setting, depth array, pose and grid
that ``DepthIntegrator``, ``integrate``, ``check_depth`` and ``check_pose`` refuse, with the
exact message, and the values at each limit that are still accepted (footprint 2 voxel edges,
a grid edge of 2^16 voxels, a rotation orthonormal to 1e-6, a pyramid of 2^24 - 1 cells, a
finite max range too long to square: it fused nothing, OverflowError, before the fix);
that a refused frame changes neither the grid nor the next frame; the stats of frames with no
return and with one; the footprint pyramid's levels, offsets and buffers for several image
sizes; the hit stamps' order (1 to 255, then cleared); the scratch kept from frame to frame and
its size in bytes; and ``depth_to_points``' float32 arithmetic, bit for bit.

White-box on purpose where the rule lives in the scratch (stamps, pyramid, kept objects): the
kernels are compiled for the dtypes documented in ``fusion_kernels`` (Pyramid, Rays, Target).
"""
import math
import re

import numpy as np
import pytest
from test_mapping_fusion import COLUMN_CAMERA, HIT, MISS, column, down, flat_depth

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.fusion import (
    DepthIntegrator,
    FusionStats,
    check_depth,
    check_pose,
    depth_to_points,
)
from nbv_mapping.grid import VoxelGrid


def exactly(message: str) -> str:
    """A ``pytest.raises`` pattern matching ``message`` whole and literally."""
    return '^' + re.escape(message) + '$'


NEGATIVE_MESSAGE = 'depth holds negative finite values; no return is 0, NaN or +-inf'
RIGID_MESSAGE = ('T_world_cam must be a rigid transform (orthonormal rotation, last row '
                 '0 0 0 1)')
FINITE_MESSAGE = 'T_world_cam must be a finite (4, 4) matrix, got shape (4, 4)'
JUST_PAST_2 = math.nextafter(2.0, 3.0)   # 2.0000000000000004


# ---- DepthIntegrator's settings ----------------------------------------------------------
@pytest.mark.parametrize('settings, message', [
    (dict(max_range=math.inf), 'max_range must be finite (<= 0: unlimited), got inf'),
    (dict(max_range=-math.inf), 'max_range must be finite (<= 0: unlimited), got -inf'),
    (dict(max_range=math.nan), 'max_range must be finite (<= 0: unlimited), got nan'),
    (dict(miss_margin=math.nan), 'miss_margin must be finite, got nan'),
    (dict(miss_margin=-math.inf), 'miss_margin must be finite, got -inf'),
    (dict(footprint=0.0), 'footprint must lie in (0, 2] voxel edges, got 0.0'),
    (dict(footprint=-0.5), 'footprint must lie in (0, 2] voxel edges, got -0.5'),
    (dict(footprint=JUST_PAST_2),
     'footprint must lie in (0, 2] voxel edges, got 2.0000000000000004'),
    (dict(footprint=2.5), 'footprint must lie in (0, 2] voxel edges, got 2.5'),
    (dict(footprint=math.nan), 'footprint must lie in (0, 2] voxel edges, got nan'),
    (dict(footprint=math.inf), 'footprint must lie in (0, 2] voxel edges, got inf')])
def test_each_bad_integrator_setting_is_refused_with_its_message(settings, message):
    with pytest.raises(ValueError, match=exactly(message)):
        DepthIntegrator(**settings)


@pytest.mark.parametrize('footprint', [5e-324, 0.7, 2.0])
def test_a_footprint_from_just_above_0_to_exactly_2_voxel_edges_fuses_the_column(footprint):
    # Every footprint covers the voxel in front of the returns (voxel 9, 0.55 m away, whose
    # footprint holds the image centre at any width), so the column comes out as by hand.
    integrator = DepthIntegrator(footprint=footprint)
    assert integrator.footprint == footprint
    grid = column()
    integrator.integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())
    assert grid.flat[8] == HIT and grid.flat[9] == MISS
    assert np.count_nonzero(grid.flat) == 2


def test_finite_ranges_and_margins_of_any_size_and_sign_are_kept_as_floats():
    for value in (-1e308, -1.0, 0.0, 1e-300, 1e308):
        integrator = DepthIntegrator(max_range=value, miss_margin=value)
        assert (integrator.max_range, integrator.miss_margin) == (value, value)
    integrator = DepthIntegrator(2, -1, 1)      # ints become floats
    assert [type(v) for v in (integrator.max_range, integrator.miss_margin,
                              integrator.footprint)] == [float, float, float]


@pytest.mark.parametrize('max_range', [1e154, 1.4e154, 1e308])
def test_a_finite_max_range_too_long_to_square_fuses_as_unlimited(max_range):
    # 1.4e154 ** 2 overflows a float: integrate raised OverflowError on every frame for a
    # max_range that the constructor accepts as finite (found writing this file's bounds).
    grid = column()
    stats = DepthIntegrator(max_range).integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())
    assert stats == FusionStats(25, 1, 1, 2)
    assert grid.flat[8] == HIT and grid.flat[9] == MISS and np.count_nonzero(grid.flat) == 2


# ---- check_depth -------------------------------------------------------------------------
# A camera whose width and height differ, so that a transposed frame is told apart.
WIDE = CameraIntrinsics(8, 6, 4.0, 4.0, 3.5, 2.5)


@pytest.mark.parametrize('depth, message', [
    (np.zeros((8, 6), np.float32), 'depth must have shape (height, width) = (6, 8), got (8, 6)'),
    (np.zeros((6, 8, 1), np.float32),
     'depth must have shape (height, width) = (6, 8), got (6, 8, 1)'),
    (np.zeros(48, np.float32), 'depth must have shape (height, width) = (6, 8), got (48,)'),
    (np.zeros((8, 6), np.uint16),   # the shape is checked first
     'depth must have shape (height, width) = (6, 8), got (8, 6)'),
    (np.zeros((6, 8), np.uint16), 'depth must be floating point metres, got dtype uint16'),
    (np.zeros((6, 8), np.int32), 'depth must be floating point metres, got dtype int32'),
    (np.zeros((6, 8), bool), 'depth must be floating point metres, got dtype bool')])
def test_check_depth_refuses_wrong_shapes_and_dtypes_with_their_messages(depth, message):
    with pytest.raises(ValueError, match=exactly(message)):
        check_depth(depth, WIDE)


@pytest.mark.parametrize('dtype', [np.float16, np.float32, np.float64])
def test_check_depth_gives_c_contiguous_float32_of_any_float_frame(dtype):
    values = np.arange(48, dtype=np.float64).reshape(6, 8) / 4.0   # exact in float16 too
    depth = np.asfortranarray(values.astype(dtype))
    out = check_depth(depth, WIDE)
    assert out.dtype == np.float32 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, values.astype(np.float32))


@pytest.mark.parametrize('no_return', [0.0, -0.0, np.nan, -np.nan, np.inf, -np.inf])
def test_no_return_values_of_either_sign_are_not_negative_depths(no_return):
    depth = np.full((6, 8), 0.5, np.float32)
    depth[2, 3] = no_return
    out = check_depth(depth, WIDE)            # negative=True by default
    np.testing.assert_array_equal(out, depth)
    assert depth_to_points(depth, WIDE).shape == (47, 3)


@pytest.mark.parametrize('negative', [-1e-45, -0.1, -3.4028235e38])  # least to largest
def test_a_negative_finite_depth_is_refused_by_default_and_kept_when_asked(negative):
    depth = np.full((6, 8), np.nan, np.float32)
    depth[5, 7] = negative
    with pytest.raises(ValueError, match=exactly(NEGATIVE_MESSAGE)):
        check_depth(depth, WIDE)
    with pytest.raises(ValueError, match=exactly(NEGATIVE_MESSAGE)):
        depth_to_points(depth, WIDE)
    kept = check_depth(depth, WIDE, negative=False)
    assert kept[5, 7] == np.float32(negative) < 0


# ---- check_pose --------------------------------------------------------------------------
def upper(off_diagonal: float) -> np.ndarray:
    """A (4, 4) identity with T[0, 1] = off_diagonal: columns 0 and 1 have the dot product
    off_diagonal exactly (1 * off_diagonal), the determinant is 1.
    """
    T = np.eye(4)
    T[0, 1] = off_diagonal
    return T


def with_entry(i: int, j: int, value: float) -> np.ndarray:
    T = np.eye(4)
    T[i, j] = value
    return T


@pytest.mark.parametrize('T, message', [
    (np.eye(3), 'T_world_cam must be a finite (4, 4) matrix, got shape (3, 3)'),
    (np.zeros(16), 'T_world_cam must be a finite (4, 4) matrix, got shape (16,)'),
    (np.eye(4)[None], 'T_world_cam must be a finite (4, 4) matrix, got shape (1, 4, 4)'),
    (with_entry(0, 3, np.inf), FINITE_MESSAGE),
    (with_entry(3, 2, np.nan), FINITE_MESSAGE),
    (upper(math.nextafter(1e-6, 1.0)), RIGID_MESSAGE),     # just past the tolerance
    (np.diag([1.0, 1.0, 1.0 + 2e-6, 1.0]), RIGID_MESSAGE),
    (np.diag([1.0, -1.0, 1.0, 1.0]), RIGID_MESSAGE),       # a reflection
    (with_entry(3, 0, 5e-324), RIGID_MESSAGE),             # last row not exactly 0 0 0 1
    (with_entry(3, 3, math.nextafter(1.0, 2.0)), RIGID_MESSAGE)])
def test_check_pose_refuses_each_kind_of_bad_pose_with_its_message(T, message):
    with pytest.raises(ValueError, match=exactly(message)):
        check_pose(T)


@pytest.mark.parametrize('T', [
    np.eye(4, dtype=np.int64), np.eye(4, dtype=np.float32), np.asfortranarray(upper(1e-6)),
    np.eye(4).tolist(), with_entry(0, 3, -1e300)])
def test_check_pose_gives_c_contiguous_float64_of_a_rigid_pose(T):
    # upper(1e-6): columns 0 and 1 off orthogonal by exactly the 1e-6 tolerance.
    out = check_pose(T)
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.shape == (4, 4)
    np.testing.assert_array_equal(out, np.asarray(T, dtype=np.float64))


# ---- integrate: refused frames and grids -------------------------------------------------
def with_negative_pixel() -> np.ndarray:
    depth = flat_depth(0.65)
    depth[2, 2] = -0.1
    return depth


@pytest.mark.parametrize('depth, T, message', [
    (np.zeros((4, 5), np.float32), down(),
     'depth must have shape (height, width) = (5, 5), got (4, 5)'),
    (np.zeros((5, 5), np.uint16), down(), 'depth must be floating point metres, got dtype uint16'),
    (with_negative_pixel(), down(),
     'depth holds 1 negative finite values; no return is 0, NaN or +-inf'),
    (flat_depth(0.65), np.eye(3), 'T_world_cam must be a finite (4, 4) matrix, got shape (3, 3)'),
    (flat_depth(0.65), np.full((4, 4), np.nan), FINITE_MESSAGE),
    (flat_depth(0.65), np.diag([1.0, 1.0, 2.0, 1.0]), RIGID_MESSAGE)],
    ids=['shape', 'dtype', 'negative', 'pose shape', 'pose not finite', 'pose not rigid'])
def test_a_refused_frame_names_its_fault_and_changes_neither_the_grid_nor_the_next_frame(
        depth, T, message):
    integrator = DepthIntegrator()
    grid = column()
    integrator.integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())
    before = grid.copy()
    with pytest.raises(ValueError, match=exactly(message)):
        integrator.integrate(grid, depth, COLUMN_CAMERA, T)
    assert grid.equals(before)
    # The integrator goes on as if the refused frame had not been: a second update of each.
    stats = integrator.integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())
    assert stats == FusionStats(25, 1, 1, 2)
    assert grid.flat[8] == np.float32(HIT + HIT) and grid.flat[9] == np.float32(MISS + MISS)
    assert np.count_nonzero(grid.flat) == 2 and (grid.revision, grid.frames_fused) == (2, 2)


# A grid 2^16 voxels long along one axis, and the depth that puts the returns in voxel 0
# (x and y: the grid is one voxel high, returns at z = 1.5 - 1.45 = 0.05) or voxel 8 (z: the
# column, returns at 0.85).
LONG = [((65536, 1, 1), 1.45, 0), ((1, 65536, 1), 1.45, 0), ((1, 1, 65536), 0.65, 8)]


@pytest.mark.parametrize('size, depth, voxel', LONG, ids=['x', 'y', 'z'])
def test_a_grid_edge_of_2_to_the_16_voxels_is_fused_and_one_more_refused(size, depth, voxel):
    grid = VoxelGrid(np.zeros(3), size, 0.1)
    stats = DepthIntegrator().integrate(grid, flat_depth(depth), COLUMN_CAMERA, down())
    assert grid.flat[voxel] == HIT and stats.hits >= 1 and grid.revision == 1
    longer = tuple(n + 1 if n > 1 else n for n in size)
    grid = VoxelGrid(np.zeros(3), longer, 0.1)
    before = grid.copy()
    with pytest.raises(ValueError, match=exactly(f'grid of {longer} voxels is larger than '
                                                 'supported')):
        DepthIntegrator().integrate(grid, flat_depth(depth), COLUMN_CAMERA, down())
    assert grid.equals(before)


def huge_grid(size):
    """A grid of billions of voxels: np.zeros maps its 8 GiB lazily (no page is touched by the
    tests below); skipped where the system refuses the mapping.
    """
    try:
        return VoxelGrid(np.zeros(3), size, 0.01)
    except MemoryError:
        pytest.skip(f'cannot map a grid of {size} voxels here')


def test_grids_of_2_to_the_31_voxels_are_refused_and_of_2_to_the_31_minus_2_accepted():
    # Voxel indices are int32: at most 2^31 - 2 voxels. 2^31 - 1 itself is prime, so no grid
    # with edges of at most 2^16 voxels has that many; 2^31 - 2 = 42966 * 49981.
    grid = huge_grid((2048, 4096, 256))             # 2^11 * 2^12 * 2^8 = 2^31, x * y = 2^23
    with pytest.raises(ValueError, match=exactly('grid of (2048, 4096, 256) voxels is larger '
                                                 'than supported')):
        DepthIntegrator().integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())
    assert (grid.revision, grid.frames_fused) == (0, 0)
    del grid
    grid = huge_grid((42966, 1, 49981))
    # Past the grid's check, the frame is refused for its pose, the check after it.
    with pytest.raises(ValueError, match=exactly(RIGID_MESSAGE)):
        DepthIntegrator().integrate(grid, flat_depth(0.65), COLUMN_CAMERA,
                                    np.diag([1.0, 1.0, 2.0, 1.0]))
    assert (grid.revision, grid.frames_fused) == (0, 0)


def test_a_pyramid_of_2_to_the_24_minus_1_cells_is_accepted_and_of_2_to_the_24_refused():
    # Levels 0 to 4, each ceil(half) of the one before, cells summed by hand:
    #   4009 x 3141: 4009*3141 + 2005*1571 + 1003*786 + 502*393 + 251*197
    #              = 12592269 + 3149855 + 788358 + 197286 + 49447 = 16777215 = 2^24 - 1
    #   4114 x 3061: 4114*3061 + 2057*1531 + 1029*766 + 515*383 + 258*192
    #              = 12592954 + 3149267 + 788214 + 197245 + 49536 = 16777216 = 2^24
    grid = column()
    camera = CameraIntrinsics(4009, 3141, 2000.0, 2000.0, 2004.0, 1570.0)
    stats = DepthIntegrator().integrate(grid, np.zeros((3141, 4009), np.float32), camera,
                                        down())
    assert stats == FusionStats(0, 0, 0, 0)
    camera = CameraIntrinsics(4114, 3061, 2000.0, 2000.0, 2056.5, 1530.0)
    with pytest.raises(ValueError, match=exactly('images of 4114x3061 pixels exceed the 2^24 - 1 '
                                                 'supported')):
        DepthIntegrator().integrate(grid, np.zeros((3061, 4114), np.float32), camera, down())
    assert grid.equals(column())


# ---- integrate: stats -------------------------------------------------------------------
@pytest.mark.parametrize('fill', [0.0, np.nan, np.inf])
def test_a_frame_without_returns_reports_all_zeros(fill):
    assert (DepthIntegrator().integrate(column(), flat_depth(fill), COLUMN_CAMERA, down())
            == FusionStats(0, 0, 0, 0))


def test_a_frame_with_a_single_return_is_fused_and_counted():
    # The one return (centre pixel, 0.65 m) hits voxel 8; voxel 9 (0.55 m) has a footprint of
    # 50 px * 0.07 m / 0.55 m = 6.4 px half-width, which covers the return: a miss.
    depth = flat_depth(np.nan)
    depth[2, 2] = 0.65
    grid = column()
    stats = DepthIntegrator().integrate(grid, depth, COLUMN_CAMERA, down())
    assert stats == FusionStats(1, 1, 1, 2)
    assert grid.flat[8] == HIT and grid.flat[9] == MISS and np.count_nonzero(grid.flat) == 2
    assert (grid.revision, grid.frames_fused) == (1, 1)


# ---- the scratch ------------------------------------------------------------------------
# The pyramid's geometry by hand: level k + 1 is ceil(level k / 2) in each direction; offsets
# of the levels in the lookup buffer, and of levels 1 to 4 in the coarse buffer (from 0).
PYRAMIDS = [
    # width, height, level widths, level heights, offsets (and the end), coarse offsets (end)
    (5, 5, [5, 3, 2, 1, 1], [5, 3, 2, 1, 1], [0, 25, 34, 38, 39, 40], [0, 0, 9, 13, 14, 15]),
    (8, 6, [8, 4, 2, 1, 1], [6, 3, 2, 1, 1], [0, 48, 60, 64, 65, 66], [0, 0, 12, 16, 17, 18]),
    (7, 1, [7, 4, 2, 1, 1], [1, 1, 1, 1, 1], [0, 7, 11, 13, 14, 15], [0, 0, 4, 6, 7, 8]),
    (1, 1, [1, 1, 1, 1, 1], [1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 1, 2, 3, 4]),
    (848, 480, [848, 424, 212, 106, 53], [480, 240, 120, 60, 30],
     [0, 407040, 508800, 534240, 540600, 542190], [0, 0, 101760, 127200, 133560, 135150])]


def prepared(width: int, height: int) -> DepthIntegrator:
    """An integrator after a frame without returns of a width x height camera (fx = fy = 40,
    principal point at the centre), footprint 0.5 edges of 0.125 m: fx * foot = 2.5 px m.
    """
    camera = CameraIntrinsics(width, height, 40.0, 40.0, (width - 1) / 2, (height - 1) / 2)
    integrator = DepthIntegrator(footprint=0.5)
    integrator.integrate(VoxelGrid(np.zeros(3), (1, 1, 12), 0.125),
                         np.full((height, width), np.nan, np.float32), camera, down())
    return integrator


@pytest.mark.parametrize('width, height, widths, heights, offsets, coarse', PYRAMIDS)
def test_the_footprint_pyramid_has_the_levels_and_shapes_worked_out_by_hand(
        width, height, widths, heights, offsets, coarse):
    p = prepared(width, height)._pyramid
    assert p.widths.tolist() == widths and p.heights.tolist() == heights
    assert p.offsets.tolist() == offsets[:-1] and p.lookup.shape == (offsets[-1],)
    assert p.coarse_offsets.tolist() == coarse[:-1] and p.coarse.shape == (coarse[-1],)
    assert p.row.shape == (width,)
    # iota counts past the longest grid edge (2^16) by one block of the miss pass (16).
    np.testing.assert_array_equal(p.iota, np.arange(65552.0, dtype=np.float32))
    # Per level: its offset, width, tile scale 2^-k and the depth up to which it is read,
    # fx * foot / (2.5 * 2^(k-1)) = 2^(1-k) m for k >= 1 (level 0's depth is not read).
    expected = np.array([[o, w, 2.0 ** -k, 2.0 ** (1 - k)]
                         for k, (o, w) in enumerate(zip(offsets, widths))], dtype=np.float32)
    np.testing.assert_array_equal(p.levels[:, :3], expected[:, :3])
    np.testing.assert_array_equal(p.levels[1:, 3], expected[1:, 3])
    # The dtypes the kernels are compiled (and cached) for (fusion_kernels.Pyramid).
    assert [a.dtype for a in p] == [np.float32, np.int64, np.int64, np.int64, np.float32,
                                    np.int64, np.float32, np.float32, np.float32]


def test_the_pixel_rays_are_float32_offsets_from_the_principal_point_over_the_focal_length():
    rays = prepared(5, 3)._rays            # cx = 2, cy = 1, fx = fy = 40
    np.testing.assert_array_equal(rays.a_cols, np.float32([-0.05, -0.025, 0.0, 0.025, 0.05]))
    np.testing.assert_array_equal(rays.a_sq, rays.a_cols * rays.a_cols)
    np.testing.assert_array_equal(rays.b_rows, np.float32([-0.025, 0.0, 0.025]))
    assert [a.dtype for a in rays[:3]] == [np.float32] * 3
    assert rays[3:] == (40.0, 40.0, 2.0, 1.0)


def test_hit_stamps_run_from_1_to_255_then_the_array_is_cleared_and_they_restart():
    integrator = DepthIntegrator()
    assert [integrator._next_stamp(10) for _ in range(255)] == list(range(1, 256))
    stamps = integrator._stamps
    assert stamps.dtype == np.uint8 and stamps.shape == (11,) and not stamps.any()
    stamps[[0, 4, 10]] = (7, 255, 1)           # as frames' hits leave them
    assert integrator._next_stamp(10) == 1
    assert integrator._stamps is stamps and not stamps.any()
    assert integrator._next_stamp(10) == 2
    # A grid of another size: a new array (one byte per voxel and the spare), from stamp 1.
    assert integrator._next_stamp(3) == 1
    assert integrator._stamps.shape == (4,) and not integrator._stamps.any()
    assert integrator._next_stamp(3) == 2


def test_the_scratch_is_kept_while_grid_and_camera_stay_and_renewed_when_they_change():
    integrator = DepthIntegrator(footprint=0.5)
    grid = column()
    integrator.integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())

    def scratch():
        return integrator._sensing, integrator._rays, integrator._pyramid, integrator._stamps

    first = scratch()
    integrator.integrate(grid, flat_depth(0.65), COLUMN_CAMERA, down())
    assert all(a is b for a, b in zip(scratch(), first))
    # Another camera: new rays and pyramid; the same sensing and stamps.
    other = CameraIntrinsics(5, 5, 40.0, 40.0, 2.0, 2.0)
    integrator.integrate(grid, flat_depth(0.65), other, down())
    now = scratch()
    assert now[0] is first[0] and now[3] is first[3]
    assert now[1] is not first[1] and now[2] is not first[2]
    # A grid of another resolution: a new sensing, footprint 0.5 * 0.125 = 0.0625 m.
    fine = VoxelGrid(np.zeros(3), (1, 1, 12), 0.125)
    integrator.integrate(fine, flat_depth(0.65), other, down())
    assert integrator._sensing is not now[0] and integrator._sensing.foot == 0.0625
    assert integrator._pyramid is not now[2] and integrator._pyramid.levels[1, 3] == 1.0


def test_scratch_bytes_adds_up_the_buffers_by_hand():
    integrator = DepthIntegrator()
    # Before any frame: no stamps, G (4 x 4 float32) and A (4 x 4 float64).
    assert integrator.scratch_bytes() == 0 + 64 + 128
    integrator.integrate(column(), flat_depth(0.65), COLUMN_CAMERA, down())
    stamps = 10 + 1                               # uint8, one per voxel and the spare
    rays = 3 * 5 * 4                              # a, a^2 (5 columns), b (5 rows), float32
    pyramid = (40 * 4                             # lookup: 25 + 9 + 4 + 1 + 1 cells
               + 3 * 5 * 8                        # offsets, widths, heights: int64
               + 15 * 4 + 5 * 8                   # coarse levels 1 to 4, their offsets
               + 5 * 4                            # row
               + 5 * 4 * 4                        # levels: 5 x 4 float32
               + (65536 + 16) * 4)                # iota
    assert integrator.scratch_bytes() == stamps + 64 + 128 + rays + pyramid == 262951


# ---- depth_to_points --------------------------------------------------------------------
def test_depth_to_points_is_float32_arithmetic_bit_for_bit():
    # With an unrotated pose every term but d * ray and the translation vanishes exactly, so
    # any float32 evaluation gives t + d * ray rounded twice: float32(t + float32(d * ray)),
    # with ray = float32((u - cx) / fx) and t = float32(translation).
    camera = CameraIntrinsics(64, 48, 57.3, 61.1, 31.7, 23.2)
    rng = np.random.default_rng(3)
    depth = (0.3 + 1.7 * rng.random((48, 64))).astype(np.float32)
    depth[5, 7] = depth[40, 0] = np.nan
    T = np.eye(4)
    T[:3, 3] = (0.1, -0.2, 0.3)
    points = depth_to_points(depth, camera, T)
    v, u = np.nonzero(np.isfinite(depth))
    d = depth[v, u]
    a = ((u - 31.7) / 57.3).astype(np.float32)
    b = ((v - 23.2) / 61.1).astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    expected = np.stack([t[0] + d * a, t[1] + d * b, t[2] + d], axis=1)
    assert expected.dtype == np.float32 and points.dtype == np.float64
    np.testing.assert_array_equal(points, expected)
    # The same in float64 from the float32 rays, rounded once at the end, differs: the check
    # tells the two apart.
    once = np.stack([0.1 + d * a.astype(np.float64), -0.2 + d * b.astype(np.float64),
                     0.3 + d.astype(np.float64)], axis=1).astype(np.float32)
    assert np.count_nonzero(once != expected) > 50
