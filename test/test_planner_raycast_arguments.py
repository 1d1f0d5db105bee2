"""The ray caster's arguments and containers: what it refuses, and the shape of what it returns.

Written against mutmut's survivors in raycast.py (see docs/testing.md). Checked here, by hand
on the three-voxel corridor of test_planner_raycast (p = 0.5, 0.9, 0.2 along x):

- every input cast_views refuses, each with its message: non-finite or mis-shaped poses, an
  unknown visibility mode, min_visibility outside [0, 1), a per-view stride below 1, a
  probability of the wrong size; and pixel_lattice's stride check;
- the inputs it accepts in another form: a probability shaped like the grid, or in float64
  (read as float32, as the grid's own);
- what it returns: the dtypes of every array, the stride and the number of rays of each view
  (a default stride per view when none is given), no views at all for no poses, and views
  in the order of the poses across the chunks of views cast together;
- voxel_classes on the edges of the uncertain band and at the sensor model's l_occupied, and
  occupancy_probability's values and dtype, and num_threads.
"""
import math
import re

import numba
import numpy as np
import pytest
from test_planner_raycast import BACKWARD, CORRIDOR, FORWARD, ONE_PIXEL, grid_of

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.geometry import look_at
from nbv_mapping.grid import VoxelGrid
from nbv_planner.raycast import (
    OCCUPIED,
    STOPS,
    UNCERTAIN,
    cast_views,
    num_threads,
    occupancy_probability,
    pixel_lattice,
    voxel_classes,
)

AWAY = look_at((-0.5, 0.5, 0.5), (-3.0, 0.5, 0.5))   # looks away from the corridor: sees nothing
# The corridor's casts by hand (test_planner_raycast): forward p_vis 1, 1 - 0.5, 0.5 (1 - 0.9);
# backward (voxel 2 first) 1, 1 - 0.2, 0.8 (1 - 0.9) = 0.08, listed by voxel index.
FORWARD_PVIS = [1.0, 0.5, 0.05]
BACKWARD_PVIS = [0.08, 0.8, 1.0]
# A 5 x 4 image: its lattice at stride 1 has 5 x 4 = 20 rays; at stride 2 (4 // 2 + 1) x
# (3 // 2 + 1) = 3 x 2 = 6; at stride 3 (4 // 3 + 1) x (3 // 3 + 1) = 2 x 2 = 4.
FIVE_BY_FOUR = CameraIntrinsics(5, 4, 4.0, 4.0, 2.0, 1.5)


def refused(message: str):
    """pytest.raises for a ValueError whose message is exactly ``message``."""
    return pytest.raises(ValueError, match=f'^{re.escape(message)}$')


def assert_cast_dtypes(casts):
    assert casts.offsets.dtype == np.int64 and casts.indices.dtype == np.int32
    assert casts.values.dtype == np.float32
    assert casts.strides.dtype == np.int32 and casts.rays.dtype == np.int64


def test_poses_that_are_not_finite_or_not_4_by_4_are_refused_with_their_shape():
    # Non-finite values in the bottom row, which the kernels never read: a NaN in the rotation
    # or the translation would leave a ray's voxel walk without an end (seen with the check
    # weakened).
    nan = FORWARD.copy()
    nan[3, 0] = np.nan
    with refused('poses must be finite (V, 4, 4) T_world_cam, got shape (1, 4, 4)'):
        cast_views(CORRIDOR, nan, ONE_PIXEL, 10.0, stride=1)
    inf = np.stack([FORWARD, BACKWARD])
    inf[1, 3, 3] = np.inf
    with refused('poses must be finite (V, 4, 4) T_world_cam, got shape (2, 4, 4)'):
        cast_views(CORRIDOR, inf, ONE_PIXEL, 10.0, stride=1)
    # Three dimensions, but not 4 x 4 matrices.
    with refused('poses must be finite (V, 4, 4) T_world_cam, got shape (2, 3, 4)'):
        cast_views(CORRIDOR, np.zeros((2, 3, 4)), ONE_PIXEL, 10.0, stride=1)


def test_an_unknown_visibility_mode_is_refused_naming_the_known_ones():
    with refused("visibility must be one of free, legacy, surface, hit, rear, got 'occupied'"):
        cast_views(CORRIDOR, FORWARD, ONE_PIXEL, 10.0, stride=1, visibility='occupied')


@pytest.mark.parametrize('min_visibility', [1.0, 1.5, -0.25])
def test_min_visibility_outside_0_to_1_is_refused(min_visibility):
    with refused(f'min_visibility must lie in [0, 1), got {min_visibility!r}'):
        cast_views(CORRIDOR, FORWARD, ONE_PIXEL, 10.0, stride=1, min_visibility=min_visibility)


def test_min_visibility_just_below_1_keeps_only_the_voxels_seen_unoccluded():
    # 0.999: the ray stops after voxel 0 (its visibility drops to 0.5).
    casts = cast_views(CORRIDOR, FORWARD, ONE_PIXEL, 10.0, stride=1, min_visibility=0.999)
    assert casts.view(0)[0].tolist() == [0]


def test_a_per_view_stride_below_1_is_refused_naming_the_strides():
    with refused('stride must be at least 1, got [2, -1]'):
        cast_views(CORRIDOR, np.stack([FORWARD, BACKWARD]), ONE_PIXEL, 10.0, stride=[2, -1])


def test_pixel_lattice_refuses_a_stride_below_1():
    for stride in (0, -3):
        with refused(f'stride must be at least 1, got {stride}'):
            pixel_lattice(10, 10, stride)


def test_a_probability_of_another_size_is_refused():
    with refused('probability holds 4 values, the grid 3'):
        cast_views(CORRIDOR, FORWARD, ONE_PIXEL, 10.0, stride=1,
                   probability=np.full(4, 0.5, np.float32))


def test_a_probability_shaped_like_the_grid_is_read_in_voxel_order():
    # p = 0, 0.5, 0.5 given as (nz, ny, nx) = (1, 1, 3): forward p_vis 1, 1, 1 - 0.5.
    q = np.array([[[0.0, 0.5, 0.5]]], np.float32)
    casts = cast_views(CORRIDOR, FORWARD, ONE_PIXEL, 10.0, stride=1, probability=q)
    idx, pv = casts.view(0)
    assert idx.tolist() == [0, 1, 2]
    np.testing.assert_allclose(pv, [1.0, 1.0, 0.5], rtol=1e-6)


def test_a_float64_probability_is_read_as_float32_as_the_grids_own():
    # float32(0.1) = 0.10000000149 > 0.1, so the visibility behind voxel 0 is 1 - float32(0.1)
    # = 0.8999999985 < 0.9, and a threshold of 0.9 ends the ray there; in float64, 1 - 0.1 is
    # 0.9 exactly and voxel 1 would be kept too.
    q = np.array([0.1, 0.5, 0.5])
    casts = cast_views(CORRIDOR, FORWARD, ONE_PIXEL, 10.0, stride=1, probability=q,
                       min_visibility=0.9)
    assert casts.view(0)[0].tolist() == [0]


def test_strides_and_rays_per_view_and_the_dtypes_of_a_cast():
    poses = np.stack([FORWARD, BACKWARD, FORWARD])
    casts = cast_views(CORRIDOR, poses, FIVE_BY_FOUR, 10.0, stride=[1, 2, 3])
    assert_cast_dtypes(casts)
    assert casts.strides.tolist() == [1, 2, 3]
    assert casts.rays.tolist() == [20, 6, 4]
    assert casts.num_voxels == 3 and casts.criterion is None and casts.visibility == 'free'
    # One stride for every view.
    one = cast_views(CORRIDOR, poses[:2], FIVE_BY_FOUR, 10.0, stride=2, visibility='legacy')
    assert_cast_dtypes(one)
    assert one.strides.tolist() == [2, 2] and one.rays.tolist() == [6, 6]
    assert one.visibility == 'legacy'


def test_no_stride_gives_each_view_its_default_stride():
    # f = 40 px, 1 m voxels. FORWARD at (-0.5, 0.5, 0.5): the farthest grid corner, (3, 0 or
    # 1, 0 or 1), is sqrt(3.5^2 + 0.5^2 + 0.5^2) = 3.5707 m away: floor(40 / (sqrt(2) 3.5707))
    # = floor(7.92) = 7. From (-2.5, 0.5, 0.5): sqrt(5.5^2 + 0.5) = 5.5453 m, floor(5.10) = 5.
    # Rays of the 64 x 48 lattice: stride 7: (63 // 7 + 1) (47 // 7 + 1) = 10 x 7 = 70;
    # stride 5: 13 x 10 = 130.
    cam = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    far = look_at((-2.5, 0.5, 0.5), (3.0, 0.5, 0.5))
    casts = cast_views(CORRIDOR, np.stack([FORWARD, far]), cam, 10.0)
    assert_cast_dtypes(casts)
    assert casts.strides.tolist() == [7, 5]
    assert casts.rays.tolist() == [70, 130]


@pytest.mark.parametrize('stride', [None, 2])
def test_no_poses_give_no_views(stride):
    casts = cast_views(CORRIDOR, np.zeros((0, 4, 4)), ONE_PIXEL, 10.0, stride=stride,
                       visibility='hit')
    assert casts.num_views == 0 and casts.offsets.tolist() == [0]
    assert casts.indices.shape == (0,) and casts.values.shape == (0,)
    assert casts.strides.shape == (0,) and casts.rays.shape == (0,)
    assert_cast_dtypes(casts)
    assert casts.num_voxels == 3 and casts.visibility == 'hit'


def test_views_beyond_one_chunk_come_back_in_the_order_of_the_poses():
    # Ten views: more than one block of views is cast at a time (eight). Views that look away
    # see nothing, one of them in the last block.
    order = ['f', 'b', 'a', 'f', 'b', 'a', 'f', 'b', 'a', 'b']
    pose = {'f': FORWARD, 'b': BACKWARD, 'a': AWAY}
    want = {'f': FORWARD_PVIS, 'b': BACKWARD_PVIS, 'a': []}
    casts = cast_views(CORRIDOR, np.stack([pose[k] for k in order]), ONE_PIXEL, 10.0, stride=1)
    assert_cast_dtypes(casts)
    assert casts.num_views == 10
    assert casts.offsets.tolist() == [0, 3, 6, 6, 9, 12, 12, 15, 18, 18, 21]
    assert casts.strides.tolist() == [1] * 10 and casts.rays.tolist() == [1] * 10
    for j, k in enumerate(order):
        idx, pv = casts.view(j)
        assert idx.tolist() == ([0, 1, 2] if want[k] else []), j
        np.testing.assert_allclose(pv, want[k], rtol=1e-6)


def test_voxel_classes_on_the_band_edges_and_at_l_occupied():
    # Log-odds: logit(0.2) and logit(0.8) as float32 (the band's edges, inside it), the float32
    # just outside each edge, 0 (never observed: uncertain; l_occupied = logit(0.5) = 0, so
    # not STOPS) and 0.5 (uncertain, beyond l_occupied).
    lower = np.float32(math.log(0.2 / 0.8))
    upper = np.float32(math.log(0.8 / 0.2))
    lo = np.array([np.nextafter(lower, np.float32(-10)), lower, 0.0, 0.5, upper,
                   np.nextafter(upper, np.float32(10))], np.float32)
    grid = VoxelGrid(np.zeros(3), (6, 1, 1), 0.1, log_odds=lo)
    assert voxel_classes(grid).dtype == np.uint8
    assert voxel_classes(grid).tolist() == [0, UNCERTAIN, UNCERTAIN, UNCERTAIN | STOPS,
                                            UNCERTAIN | STOPS, OCCUPIED | STOPS]


def test_occupancy_probability_is_float32_in_voxel_order():
    # p of log-odds 0, log 9, -log 9 (x = 0, 1, 2), as (nz, ny, nx) = (1, 1, 3).
    grid = grid_of(np.array([[[0.5, 0.9, 0.1]]]))
    p = occupancy_probability(grid)
    assert p.dtype == np.float32 and p.shape == (3,)
    np.testing.assert_allclose(p, [0.5, 0.9, 0.1], rtol=1e-6)


def test_num_threads_is_numbas_thread_count():
    n = num_threads()
    assert type(n) is int and n == numba.get_num_threads() >= 1
