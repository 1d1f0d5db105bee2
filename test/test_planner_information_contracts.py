"""Scoring containers and the crossed-set cache: hand-built casts and the three-voxel corridor.

Written against mutmut's survivors in information.py (see docs/testing.md). Checked here:

- voxel_information: scored views keep their cast's visibility, strides and rays and have the
  documented dtypes; the per-voxel value may come shaped like the grid, and is read as
  float32; a value of the wrong size is refused with its message; the normalised criterion
  divides by the view's own number of voxels (one voxel: by 1);
- CrossedSetCache.casts: new views are cast with the probability and the visibility mode
  asked for; views found come back in the order asked, new ones kept after the old; no stride
  means each view's default stride, and such views are found again; every part of the
  geometry (grid, range, visibility) keys its own views; poses are keyed by their float64
  values; a batch's cast time is split evenly over its views; the bound on kept views evicts
  the least recently used geometries, keeps those within it, and keeps a request larger than
  the bound whole; a new cache is empty;
- score_candidates, scores_from_dense, unscored, sparse_from_dense, CandidateScores.layout
  and marginal_gains: default criteria, refusals with their messages, dtypes of the empty
  views, the threshold MIN_INFORMATION applied as voxel_information applies it.

Hand values on the corridor (p = 0.5, 0.9, 0.2 along x, one ray along its axis), 'free' p_vis:
forward 1, 0.5, 0.05; backward (voxel 2 first) 0.08, 0.8, 1 by voxel index; from inside voxel
1 looking +x: voxels 1, 2 with 1, 1 - 0.9 = 0.1. 'legacy' forward: 1, 0.5, 0.5 * 0.9 = 0.45.
"""
import re
import time

import numpy as np
import pytest
from test_planner_raycast import BACKWARD, CORRIDOR, FORWARD, ONE_PIXEL, grid_of

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.geometry import look_at
from nbv_planner.information import (
    MIN_INFORMATION,
    CandidateScores,
    CrossedSetCache,
    marginal_gains,
    score_candidates,
    scores_from_dense,
    sparse_from_dense,
    unscored,
    view_gains,
    voxel_information,
)
from nbv_planner.views import SparseViews

INSIDE = look_at((1.5, 0.5, 0.5), (3.0, 0.5, 0.5))
PVIS = {'forward': ([0, 1, 2], [1.0, 0.5, 0.05]), 'backward': ([0, 1, 2], [0.08, 0.8, 1.0]),
        'inside': ([1, 2], [1.0, 0.1])}
PROB = np.array([0.5, 0.9, 0.2], np.float32)   # the corridor's own probabilities


def refused(message: str):
    """pytest.raises for a ValueError whose message is exactly ``message``."""
    return pytest.raises(ValueError, match=f'^{re.escape(message)}$')


def assert_view(views, j, indices, values):
    idx, val = views.view(j)
    assert idx.tolist() == indices, j
    np.testing.assert_allclose(val, values, rtol=1e-6, atol=1e-7)


def hand_cast(offsets, indices, values, num_voxels, visibility, strides=None, rays=None):
    """A cast (criterion None) built by hand."""
    return SparseViews(np.asarray(offsets, np.int64), np.asarray(indices, np.int32),
                       np.asarray(values, np.float32), num_voxels, None, visibility,
                       None if strides is None else np.asarray(strides, np.int32),
                       None if rays is None else np.asarray(rays, np.int64))


# ---- voxel_information ---------------------------------------------------------------------
def test_scored_views_keep_the_casts_visibility_strides_and_rays():
    # oa_legacy: VI = w value; value 1, 0.5, 0.25. View 0 (w 1, 0.5, 0.05): 1, 0.25, 0.0125;
    # view 1 (voxels 0, 2, w 1, 0.25): 1, 0.0625.
    casts = hand_cast([0, 3, 5], [0, 1, 2, 0, 2], [1.0, 0.5, 0.05, 1.0, 0.25], 3, 'legacy',
                      strides=[3, 2], rays=[7, 11])
    views = voxel_information(casts, np.array([1.0, 0.5, 0.25], np.float32), 'oa_legacy')
    assert views.criterion == 'oa_legacy' and views.visibility == 'legacy'
    assert views.strides.tolist() == [3, 2] and views.rays.tolist() == [7, 11]
    assert views.offsets.dtype == np.int64 and views.indices.dtype == np.int32
    assert views.values.dtype == np.float32 and views.num_voxels == 3
    assert views.offsets.tolist() == [0, 3, 5]
    assert_view(views, 0, [0, 1, 2], [1.0, 0.25, 0.0125])
    assert_view(views, 1, [0, 2], [1.0, 0.0625])


def test_the_value_may_be_shaped_like_the_grid():
    # VE: VI = value on every voxel of the view; value given as (nz, ny, nx) = (1, 1, 3).
    casts = hand_cast([0, 3], [0, 1, 2], [1.0, 0.5, 0.05], 3, 'free')
    views = voxel_information(casts, np.array([[[1.0, 0.5, 0.25]]], np.float32), 've')
    assert_view(views, 0, [0, 1, 2], [1.0, 0.5, 0.25])


def test_the_value_is_read_as_float32_before_the_threshold():
    # float32(1e-9) = 9.99999972e-10 < MIN_INFORMATION: a float64 value of exactly 1e-9 is
    # left out, as the float32 value the criteria produce would be.
    casts = hand_cast([0, 3], [0, 1, 2], [1.0, 1.0, 1.0], 3, 'free')
    views = voxel_information(casts, np.array([1.0, MIN_INFORMATION, 0.5]), 've')
    assert_view(views, 0, [0, 2], [1.0, 0.5])


def test_a_value_of_another_size_is_refused():
    casts = hand_cast([0, 1], [0], [1.0], 3, 'free')
    with refused('value holds 4 numbers, the grid 3'):
        voxel_information(casts, np.ones(4, np.float32), 've')


def test_average_entropy_divides_by_the_views_own_number_of_voxels():
    # 'hit' casts record w = 1. Value 0.2, 0.6, 0.9. View 0 holds voxel 2 alone: 0.9 / 1;
    # view 1 holds nothing; view 2 voxels 0 and 1: 0.2 / 2, 0.6 / 2.
    casts = hand_cast([0, 1, 1, 3], [2, 0, 1], [1.0, 1.0, 1.0], 3, 'hit')
    views = voxel_information(casts, np.array([0.2, 0.6, 0.9], np.float32), 'average_entropy')
    assert views.offsets.tolist() == [0, 1, 1, 3]
    assert_view(views, 0, [2], [0.9])
    assert_view(views, 2, [0, 1], [0.1, 0.3])


# ---- CrossedSetCache -----------------------------------------------------------------------
def test_a_new_cache_is_empty_and_bounded_to_80_views():
    cache = CrossedSetCache()
    assert len(cache) == 0 and cache.last_views == () and cache.max_views == 80


def test_new_views_are_cast_with_the_probability_and_visibility_asked_for():
    # Probability 0, 0.5, 0.5 instead of the grid's: forward p_vis 1, 1, 0.5; backward (voxel
    # 2 first) 1, 0.5, 0.25.
    cache = CrossedSetCache()
    q = np.array([0.0, 0.5, 0.5], np.float32)
    kept, cast_now = cache.casts(CORRIDOR, np.stack([FORWARD, BACKWARD]), ONE_PIXEL, 10.0, 1,
                                 'free', q)
    assert cast_now == 2 and kept.visibility == 'free'
    assert_view(kept, 0, [0, 1, 2], [1.0, 1.0, 0.5])
    assert_view(kept, 1, [0, 1, 2], [0.25, 0.5, 1.0])
    legacy, cast_now = cache.casts(CORRIDOR, FORWARD[None], ONE_PIXEL, 10.0, 1, 'legacy', PROB)
    assert cast_now == 1 and legacy.visibility == 'legacy'
    assert_view(legacy, 0, [0, 1, 2], [1.0, 0.5, 0.45])


def test_views_come_back_in_the_order_asked_and_new_ones_are_kept_after_the_old():
    cache = CrossedSetCache()
    cache.casts(CORRIDOR, FORWARD[None], ONE_PIXEL, 10.0, 1, 'free', PROB)
    views, cast_now = cache.casts(CORRIDOR, np.stack([BACKWARD, FORWARD, INSIDE]), ONE_PIXEL,
                                  10.0, 1, 'free', PROB)
    assert cast_now == 2 and len(cache) == 3
    assert [new for _, new in cache.last_views] == [True, False, True]
    for j, name in enumerate(['backward', 'forward', 'inside']):
        assert_view(views, j, *PVIS[name])
    # All three found again, in yet another order, a pose twice.
    views, cast_now = cache.casts(CORRIDOR, np.stack([INSIDE, FORWARD, BACKWARD, INSIDE]),
                                  ONE_PIXEL, 10.0, 1, 'free', PROB)
    assert cast_now == 0 and len(cache) == 3
    assert [new for _, new in cache.last_views] == [False] * 4
    for j, name in enumerate(['inside', 'forward', 'backward', 'inside']):
        assert_view(views, j, *PVIS[name])


def test_no_stride_casts_each_view_at_its_default_stride_and_finds_it_again():
    # f = 40 px from (-0.5, 0.5, 0.5): stride floor(40 / (sqrt(2) 3.5707)) = 7
    # (test_planner_raycast_arguments).
    cam = CameraIntrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    cache = CrossedSetCache()
    views, cast_now = cache.casts(CORRIDOR, FORWARD[None], cam, 10.0, None, 'free', PROB)
    assert cast_now == 1 and views.strides.tolist() == [7]
    again, cast_now = cache.casts(CORRIDOR, FORWARD[None], cam, 10.0, None, 'free', PROB)
    assert cast_now == 0 and again.strides.tolist() == [7]
    np.testing.assert_array_equal(again.indices, views.indices)


def test_each_part_of_the_geometry_keys_its_own_views():
    cache = CrossedSetCache()
    cache.casts(CORRIDOR, FORWARD[None], ONE_PIXEL, 10.0, 1, 'free', PROB)
    # Range 1.7 m from x = -0.5 ends at x = 1.2: voxels 0 and 1 only.
    short, cast_now = cache.casts(CORRIDOR, FORWARD[None], ONE_PIXEL, 1.7, 1, 'free', PROB)
    assert cast_now == 1
    assert_view(short, 0, [0, 1], [1.0, 0.5])
    _, cast_now = cache.casts(CORRIDOR, FORWARD[None], ONE_PIXEL, 10.0, 1, 'legacy', PROB)
    assert cast_now == 1
    moved = grid_of(np.array([[[0.5, 0.9, 0.2]]]), origin=(0.5, 0.0, 0.0))
    _, cast_now = cache.casts(moved, FORWARD[None], ONE_PIXEL, 10.0, 1, 'free', PROB)
    assert cast_now == 1
    _, cast_now = cache.casts(CORRIDOR, FORWARD[None], ONE_PIXEL, 10.0, 1, 'free', PROB)
    assert cast_now == 0 and len(cache) == 4


def test_poses_are_keyed_by_their_float64_values():
    # The corridor's poses hold 0, +-1, +-0.5 and 3.5 only: exact in float32.
    cache = CrossedSetCache()
    cache.casts(CORRIDOR, np.stack([FORWARD, BACKWARD]), ONE_PIXEL, 10.0, 1, 'free', PROB)
    single = np.stack([BACKWARD, FORWARD]).astype(np.float32)
    views, cast_now = cache.casts(CORRIDOR, single, ONE_PIXEL, 10.0, 1, 'free', PROB)
    assert cast_now == 0 and len(cache) == 2
    assert_view(views, 0, *PVIS['backward'])


def test_a_batchs_cast_time_is_split_evenly_over_its_views():
    cache = CrossedSetCache()
    poses = np.stack([FORWARD, BACKWARD, INSIDE, look_at((-0.5, 0.5, 0.5), (3.0, 0.6, 0.5))])
    t0 = time.perf_counter()
    cache.casts(CORRIDOR, poses, ONE_PIXEL, 10.0, 1, 'free', PROB)
    elapsed = time.perf_counter() - t0
    seconds = [s for s, _ in cache.last_views]
    assert len(set(seconds)) == 1 and seconds[0] > 0
    assert sum(seconds) <= elapsed


def ranges_cast(cache, max_range, poses=(FORWARD, BACKWARD)):
    """Views cast now for ``poses`` in the geometry of ``max_range`` (one geometry per range)."""
    return cache.casts(CORRIDOR, np.stack(poses), ONE_PIXEL, max_range, 1, 'free', PROB)[1]


def test_geometries_within_the_bound_are_all_kept():
    cache = CrossedSetCache(max_views=4)
    assert ranges_cast(cache, 10.0) == 2 and ranges_cast(cache, 9.0) == 2
    assert len(cache) == 4   # exactly the bound
    assert ranges_cast(cache, 10.0) == 0 and ranges_cast(cache, 9.0) == 0


def test_the_least_recently_used_geometry_goes_first():
    cache = CrossedSetCache(max_views=4)
    ranges_cast(cache, 10.0)
    ranges_cast(cache, 9.0)
    assert ranges_cast(cache, 10.0) == 0    # used again: now the most recent
    assert ranges_cast(cache, 8.0) == 2     # over the bound: range 9 goes
    assert len(cache) == 4
    assert ranges_cast(cache, 10.0) == 0
    assert ranges_cast(cache, 9.0) == 2


def test_two_geometries_over_the_bound_keep_the_newer():
    cache = CrossedSetCache(max_views=4)
    ranges_cast(cache, 10.0)
    assert ranges_cast(cache, 9.0, (FORWARD, BACKWARD, INSIDE)) == 3
    assert len(cache) == 3
    assert ranges_cast(cache, 9.0, (FORWARD, BACKWARD, INSIDE)) == 0
    assert ranges_cast(cache, 10.0) == 2


def test_a_request_larger_than_the_bound_is_kept_whole():
    cache = CrossedSetCache(max_views=2)
    assert ranges_cast(cache, 10.0, (FORWARD, BACKWARD, INSIDE)) == 3
    assert len(cache) == 3
    assert ranges_cast(cache, 10.0, (INSIDE, FORWARD, BACKWARD)) == 0


# ---- scoring whole candidate sets and the dense constructors -------------------------------
def test_score_candidates_scores_oa_by_default():
    # OA forward = 1 * 1 + 0.5 * 0.4689956 + 0.05 * 0.7219281 (test_planner_raycast).
    scores = score_candidates(CORRIDOR, {'a': FORWARD[None]}, ONE_PIXEL, 10.0, stride=1)
    assert scores.criterion == 'oa' and scores.views.criterion == 'oa'
    assert scores.gains['a'][0] == pytest.approx(1.2705942, abs=2e-6)


def test_score_candidates_refuses_no_arms():
    with refused('score_candidates needs at least one arm with candidates'):
        score_candidates(CORRIDOR, {}, ONE_PIXEL, 10.0, 'oa', stride=1)


def test_unscored_candidates_hold_empty_views_of_the_documented_dtypes():
    blank = unscored({'x': 2, 'y': 1})
    views = blank.views
    assert views.num_views == 3 and views.offsets.dtype == np.int64
    assert views.offsets.tolist() == [0, 0, 0, 0]
    assert views.indices.dtype == np.int32 and views.indices.shape == (0,)
    assert views.values.dtype == np.float32 and views.values.shape == (0,)
    assert blank.map_revision == 0 and blank.timings == {}
    assert blank.gains['x'].tolist() == [0.0, 0.0] and blank.gains['y'].tolist() == [0.0]


def test_layout_refuses_counts_that_do_not_match_the_views():
    with refused('3 candidates but 2 views'):
        CandidateScores.layout({'x': 1, 'y': 2}, sparse_from_dense(np.eye(2)))


def test_scores_from_dense_carry_their_criterion_oa_by_default():
    rows = {'x': [[1.0, 0.0]], 'y': [[0.0, 0.5], [0.25, 0.25]]}
    default = scores_from_dense(rows)
    assert default.criterion == 'oa' and default.views.criterion == 'oa'
    assert default.map_revision == 0
    ve = scores_from_dense(rows, 've')
    assert ve.criterion == 've' and ve.views.criterion == 've'
    np.testing.assert_allclose(ve.gains['y'], [0.5, 0.5])


def test_scores_from_dense_refuses_no_arms_and_arms_over_different_voxels():
    with refused('scores_from_dense needs at least one arm'):
        scores_from_dense({})
    with refused('every arm must cover the same number of voxels'):
        scores_from_dense({'x': [[1.0, 0.0]], 'y': [[1.0, 0.0, 0.0]]})


def test_sparse_from_dense_keeps_float32_values():
    sv = sparse_from_dense(np.array([[0.0, 0.1], [0.3, 0.0]]))
    assert sv.values.dtype == np.float32 and sv.indices.dtype == np.int32
    assert sv.offsets.dtype == np.int64
    np.testing.assert_array_equal(sv.values, np.array([0.1, 0.3], np.float32))


@pytest.mark.parametrize('rows', [[[0.5, np.nan]], [[np.inf, 0.0]], [[-0.5, 0.0]], [1.0, 0.5],
                                  np.ones((1, 2, 2))])
def test_sparse_from_dense_refuses_rows_that_are_not_finite_non_negative_2d(rows):
    shape = np.shape(rows)
    with refused(f'rows must be a finite non-negative (V, N) array, got shape {shape}'):
        sparse_from_dense(rows)


def test_sparse_from_dense_leaves_out_what_voxel_information_leaves_out():
    # float32(MIN_INFORMATION) = 9.99999972e-10 lies below MIN_INFORMATION: voxel_information
    # leaves it out (its kernel compares in float64), and so must the dense constructor.
    tiny = np.float32(MIN_INFORMATION)
    assert float(tiny) < MIN_INFORMATION
    casts = hand_cast([0, 2], [0, 1], [1.0, 1.0], 3, 'free')
    scored = voxel_information(casts, np.array([0.5, tiny, 0.0], np.float32), 've')
    dense = sparse_from_dense(np.array([[0.5, tiny, 0.0]], np.float32), 've')
    assert scored.indices.tolist() == [0]
    assert dense.indices.tolist() == [0]
    # The next float32 up, 1.00000008e-09, is kept.
    above = np.nextafter(tiny, np.float32(1.0))
    assert sparse_from_dense(np.array([[above, 0.0]], np.float32)).indices.tolist() == [0]


def test_marginal_gains_refuse_a_view_id_one_past_the_last():
    views = sparse_from_dense(np.array([[1.0, 0.0], [0.0, 1.0]]))
    m = np.zeros(2, np.float32)
    assert marginal_gains(views, m, [1]).tolist() == [1.0]
    with refused('view ids must lie in [0, 2), got [2]'):
        marginal_gains(views, m, [2])
    with refused('view ids must lie in [0, 2), got [-1  0]'):
        marginal_gains(views, m, [-1, 0])
    assert view_gains(views).tolist() == [1.0, 1.0]
