"""Volumetric information of candidate views: VI per voxel, F per view, G per view tuple.

Per voxel v seen by view s, VI(v, s) is one criterion's per-voxel information, as the table
of criteria (:mod:`nbv_planner.criteria`) defines it (Lauri et al., eqs. 4-5, H in bits):

- ``ve``: VE(v, s) = H(X_v) for v in V_s (eq. 4);
- ``oa``: OA(v, s) = p_vis(v) H(X_v) with p_vis the product of (1 - p_u) over the voxels u
  before v on the ray (eq. 5, with the visibility of Delmerico et al. 2018);
- ``oa_legacy``: the same with the product of p_u, as the paper's sentence and
  rpg_ig_active_reconstruction compute it. Kept only to reproduce that behaviour: it rewards
  looking through occupied voxels;
- the expected information gain under the sensor model and Delmerico et al.'s criteria, as
  the table describes them.

F(X, s) = sum over v of VI(v, s) (eq. 6); G(X, (s^1..s^n)) = sum over v of max_i VI(v, s^i)
(eq. 7). G is evaluated incrementally: with m the voxelwise max of the views taken so far,
the gain of one more view j is ``sum over v in V_j of max(0, VI_j(v) - m(v))``, so a tuple's G is
F of its first view plus the gains of the others in turn.

:func:`score_candidates` is the one scoring path: the planner node, the offline experiment,
its stride check and the bench all call it.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import hashlib
import time

from numba import njit, prange
import numpy as np

from nbv_mapping.camera import CameraIntrinsics
from nbv_mapping.grid import VoxelGrid
from nbv_planner import raycast
from nbv_planner.candidates import as_candidate_array
from nbv_planner.criteria import lookup
from nbv_planner.raycast import cast_views, occupancy_probability
from nbv_planner.views import SparseViews, join_views

# VI below this [bits] is left out of the sparse vectors: at most N * 1e-9 bits per view (0.0005
# bits on the 1 cm default cell). It lets weighted (OA) rays stop once their visibility falls
# below it (the per-voxel values are at most 1 bit, so such voxels could only add less), which
# makes OA casts several times shorter with identical kept values.
MIN_INFORMATION = 1e-9


def voxel_information(casts: SparseViews, value: np.ndarray, criterion: str) -> SparseViews:
    """VI of every (view, crossed voxel) of ``casts`` for ``criterion``.

    Args:
        casts: a cast (values = the max weight, e.g. p_vis) in the criterion's visibility
            mode.
        value: (N,) float32 the criterion's per-voxel quantity on this map
            (``criteria.Criterion.value`` of the grid and its occupancy probabilities).
    """
    row = lookup(criterion)
    if casts.criterion is not None:
        raise ValueError(f'voxel_information needs a cast, got views scored for '
                         f'{casts.criterion!r}')
    if casts.visibility != row.visibility:
        raise ValueError(f'criterion {criterion!r} needs casts with visibility '
                         f'{row.visibility!r} (legacy: the product of p_u), got '
                         f'{casts.visibility!r}')
    value = np.asarray(value, dtype=np.float32).reshape(-1)
    if value.size != casts.num_voxels:
        raise ValueError(f'value holds {value.size} numbers, the grid {casts.num_voxels}')
    scale = 1 if row.weighted else 0
    weights = casts.values
    if row.normalised:
        # VI = value * w / |V_s|: the weights carry the view's 1 / |V_s| (w = 1 unweighted).
        sizes = np.diff(casts.offsets)
        per_view = 1.0 / np.maximum(sizes, 1).astype(np.float64)
        base = weights if row.weighted else np.ones_like(weights)
        weights = (base * np.repeat(per_view, sizes)).astype(np.float32)
        scale = 1
    counts = _count_informative(casts.offsets, casts.indices, weights, value, scale,
                                MIN_INFORMATION)
    offsets = np.zeros(casts.num_views + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    indices = np.empty(int(offsets[-1]), dtype=np.int32)
    values = np.empty(int(offsets[-1]), dtype=np.float32)
    _fill_informative(casts.offsets, casts.indices, weights, value, scale,
                      MIN_INFORMATION, offsets, indices, values)
    return SparseViews(offsets, indices, values, casts.num_voxels, criterion, casts.visibility,
                       casts.strides, casts.rays)


@njit(cache=True, inline='always')
def _vi(p_vis, h, scale):
    return h * p_vis if scale else h


@njit(cache=True, parallel=True, nogil=True)
def _count_informative(offsets, idx, p_vis, entropy, scale, threshold):
    counts = np.zeros(offsets.shape[0] - 1, dtype=np.int64)
    for j in prange(offsets.shape[0] - 1):
        c = 0
        for e in range(offsets[j], offsets[j + 1]):
            if _vi(p_vis[e], entropy[idx[e]], scale) >= threshold:
                c += 1
        counts[j] = c
    return counts


@njit(cache=True, parallel=True, nogil=True)
def _fill_informative(offsets, idx, p_vis, entropy, scale, threshold, out_offsets, out_idx,
                      out_val):
    for j in prange(offsets.shape[0] - 1):
        k = out_offsets[j]
        for e in range(offsets[j], offsets[j + 1]):
            v = _vi(p_vis[e], entropy[idx[e]], scale)
            if v >= threshold:
                out_idx[k] = idx[e]
                out_val[k] = v
                k += 1


def view_gains(views: SparseViews) -> np.ndarray:
    """(V,) float64 F of every view [bits] (eq. 6)."""
    zero = np.zeros(views.num_voxels, dtype=np.float32)
    return marginal_gains(views, zero, np.arange(views.num_views))


def marginal_gains(views: SparseViews, taken_max: np.ndarray,
                   view_ids: Sequence[int] | np.ndarray) -> np.ndarray:
    """(len(view_ids),) float64 gain in G of adding each view to those already taken.

    Args:
        taken_max: (N,) float32 voxelwise max VI of the views taken (zeros: none), see
            :func:`merge_view`.
    """
    ids = np.ascontiguousarray(view_ids, dtype=np.int64).reshape(-1)
    if ids.size and (ids.min() < 0 or ids.max() >= views.num_views):
        raise ValueError(f'view ids must lie in [0, {views.num_views}), got {ids}')
    return _marginal_gains(taken_max, views.offsets, views.indices, views.values, ids)


def merge_view(views: SparseViews, taken_max: np.ndarray, view_id: int) -> None:
    """In place: taken_max (N,) float32 = max(taken_max, VI of view ``view_id``)."""
    _merge_max(taken_max, views.offsets, views.indices, views.values, int(view_id))


def tuple_gain(views: SparseViews, view_ids: Sequence[int]) -> float:
    """G [bits] of the views ``view_ids`` taken together (eq. 7)."""
    m = np.zeros(views.num_voxels, dtype=np.float32)
    g = 0.0
    for j in view_ids:
        g += float(marginal_gains(views, m, [j])[0])
        merge_view(views, m, j)
    return g


def shared_min(views: SparseViews, a: int, b: int) -> float:
    """Sum over the voxels two views share of min(VI_a, VI_b): G(a, b) = F_a + F_b - this."""
    ia, va = views.view(a)
    ib, vb = views.view(b)
    _, pa, pb = np.intersect1d(ia, ib, assume_unique=True, return_indices=True)
    return float(np.minimum(va[pa], vb[pb]).astype(np.float64).sum())


@njit(cache=True, parallel=True, nogil=True)
def _marginal_gains(m, offsets, idx, val, ids):
    out = np.zeros(ids.shape[0])
    for k in prange(ids.shape[0]):
        j = ids[k]
        s = 0.0
        for e in range(offsets[j], offsets[j + 1]):
            g = val[e] - m[idx[e]]
            if g > 0.0:
                s += g
        out[k] = s
    return out


@njit(cache=True)
def _merge_max(m, offsets, idx, val, j):
    for e in range(offsets[j], offsets[j + 1]):
        i = idx[e]
        if val[e] > m[i]:
            m[i] = val[e]


# ---- scoring whole candidate sets ---------------------------------------------------------
@dataclass
class CandidateScores:
    """VI of every candidate of several arms on one map, ready for the strategies.

    Built only by :meth:`layout` (score_candidates, unscored, scores_from_dense).

    Attributes:
        arms: arm names, in the order their views are stored.
        first_view: arm -> id of its pose 0 in ``views``; its poses are consecutive.
        counts: arm -> number of candidates k_i.
        views: the sparse VI of all candidates of all arms (their strides in ``views.strides``).
        gains: arm -> (k_i,) float64 F of each candidate [bits].
        criterion: a name of criteria.CRITERIA; None for :func:`unscored` candidates.
        timings: seconds spent: 'cast', 'information'.
        map_revision: revision of the grid scored.
    """

    arms: tuple[str, ...]
    first_view: dict[str, int]
    counts: dict[str, int]
    views: SparseViews
    gains: dict[str, np.ndarray]
    criterion: str | None
    timings: dict[str, float] = field(default_factory=dict)
    map_revision: int = 0

    @classmethod
    def layout(cls, counts: Mapping[str, int], views: SparseViews,
               timings: dict[str, float] | None = None, map_revision: int = 0
               ) -> CandidateScores:
        """Scores of ``views`` stored arm after arm, ``counts[arm]`` views each, in the order
        of ``counts``; F of every view computed here (eq. 6).
        """
        arms = tuple(counts)
        sizes = [int(counts[a]) for a in arms]
        if sum(sizes) != views.num_views:
            raise ValueError(f'{sum(sizes)} candidates but {views.num_views} views')
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int).tolist()
        f = view_gains(views)
        return cls(arms, dict(zip(arms, starts)), dict(zip(arms, sizes)), views,
                   {a: f[s:s + k].copy() for a, s, k in zip(arms, starts, sizes)},
                   views.criterion, dict(timings or {}), int(map_revision))

    def view_ids(self, arm: str) -> np.ndarray:
        """(k_i,) int64 ids in ``views`` of the arm's candidates, by pose index."""
        return self.first_view[arm] + np.arange(self.counts[arm], dtype=np.int64)


class CrossedSetCache:
    """The crossed voxel sets V_s of candidate views, for criteria whose casts no map changes.

    V_s depends only on the grid's geometry, the pose, the camera, the range and the stride,
    so an unweighted criterion (ve, ``Criterion.map_free_casts``) needs no ray casting on a new
    map once the sets are known. Views are kept per (geometry, camera, range, visibility mode)
    and found per (pose, stride): a request for views already cast, in any order or subset (the
    experiment's open poses), casts nothing; one with new poses casts only those. Holds at most
    ``max_views`` views (the oldest geometries go first; a geometry outgrowing the bound starts
    afresh), besides those of the current request.

    Each view keeps the seconds its cast took (a batch's ``cast_views`` time split evenly over
    the views it cast), so that a caller sharing the cache across tasks can count the casts it
    reads as if it had made them: :attr:`last_views` holds, per view of the last request in its
    order, (those seconds, whether this request cast it).
    """

    # 4 sets of the default cell's 20 candidates: ~180 MiB at full density on its 1 cm grid
    # (2.2 MiB per view), the bound the node's cache of 4 candidate configurations had.
    def __init__(self, max_views: int = 80) -> None:
        self.max_views = int(max_views)
        # geometry key -> (casts of every view kept, (pose digest, stride) -> view id,
        # view id -> seconds its cast took)
        self._entries: dict[tuple, tuple[SparseViews, dict[tuple, int], list[float]]] = {}
        self.last_views: tuple[tuple[float, bool], ...] = ()

    def __len__(self) -> int:
        """Views kept, over all geometries."""
        return sum(views.num_views for views, _, _ in self._entries.values())

    def casts(self, grid: VoxelGrid, poses: np.ndarray, intrinsics: CameraIntrinsics,
              max_range: float, stride: int | None, visibility: str,
              probability: np.ndarray) -> tuple[SparseViews, int]:
        """(full-length casts of ``poses`` (V, 4, 4) in their order, views cast anew now).

        ``probability``: (N,) float32 occupancy probabilities of ``grid``, for the casts of
        new views (their p_vis; a map-free criterion reads only which voxels they cross).
        """
        geometry = (grid.origin.tobytes(), tuple(grid.size), float(grid.resolution),
                    intrinsics, float(max_range), visibility)
        per_view = [None] * len(poses) if stride is None else \
            np.broadcast_to(np.asarray(stride, dtype=np.int64), (len(poses),)).tolist()
        keys = [(hashlib.sha1(np.ascontiguousarray(T, dtype=np.float64).tobytes()).digest(), s)
                for T, s in zip(poses, per_view)]
        kept, index, seconds = self._entries.get(geometry, (None, {}, []))
        missing = list(dict.fromkeys(k for k in keys if k not in index))
        if missing and kept is not None and kept.num_views + len(missing) > self.max_views:
            kept, index, seconds = None, {}, []
            missing = list(dict.fromkeys(keys))
        if missing:
            rows = [keys.index(k) for k in missing]
            t0 = time.perf_counter()
            new = cast_views(grid, poses[rows], intrinsics, max_range,
                             None if stride is None else [per_view[j] for j in rows],
                             visibility=visibility, probability=probability,
                             min_visibility=0.0)
            seconds = seconds + [(time.perf_counter() - t0) / len(missing)] * len(missing)
            base = 0 if kept is None else kept.num_views
            index.update({k: base + i for i, k in enumerate(missing)})
            kept = new if kept is None else join_views([kept, new])
        self._entries.pop(geometry, None)
        self._entries[geometry] = (kept, index, seconds)   # the most recent geometry last
        while len(self._entries) > 1 and len(self) > self.max_views:
            self._entries.pop(next(iter(self._entries)))
        ids = [index[k] for k in keys]
        new_keys = set(missing)
        self.last_views = tuple((seconds[i], k in new_keys) for i, k in zip(ids, keys))
        if ids == list(range(kept.num_views)):
            return kept, len(missing)
        return kept.select(ids), len(missing)


def score_candidates(grid: VoxelGrid, candidates: Mapping[str, np.ndarray],
                     intrinsics: CameraIntrinsics, max_range: float, criterion: str = 'oa',
                     stride: int | None = None,
                     crossed_sets: CrossedSetCache | None = None) -> CandidateScores:
    """Cast and score every candidate of every arm on ``grid`` (all views in one parallel cast).

    Args:
        candidates: arm -> (k_i, 4, 4) float64 T_world_cam, k_i >= 1.
        criterion: a name of criteria.CRITERIA.
        stride: pixel stride; None = full density (:func:`raycast.default_stride` per view).
        crossed_sets: where a criterion with map-free casts (ve) keeps and finds the views'
            crossed sets (None: cast anew); the others ignore it.
    """
    row = lookup(criterion)
    if not candidates:
        raise ValueError('score_candidates needs at least one arm with candidates')
    sets = {a: as_candidate_array(c) for a, c in candidates.items()}
    poses = np.concatenate(list(sets.values()))
    t0 = time.perf_counter()
    prob = occupancy_probability(grid)
    if row.map_free_casts and crossed_sets is not None:
        casts, _ = crossed_sets.casts(grid, poses, intrinsics, max_range, stride,
                                      row.visibility, prob)
    else:
        # Only p_vis-weighted values may lose the voxels below MIN_INFORMATION; an unweighted
        # criterion counts a voxel at any visibility.
        casts = cast_views(grid, poses, intrinsics, max_range, stride,
                           visibility=row.visibility, probability=prob,
                           min_visibility=MIN_INFORMATION if row.weighted else 0.0)
    t1 = time.perf_counter()
    views = voxel_information(casts, row.value(grid, prob), criterion)
    scores = CandidateScores.layout({a: len(s) for a, s in sets.items()}, views,
                                    map_revision=grid.revision)
    scores.timings.update(cast=t1 - t0, information=time.perf_counter() - t1)
    return scores


def unscored(counts: Mapping[str, int]) -> CandidateScores:
    """Candidates with no voxel information (every F and G 0): all the random strategy reads.

    ``counts``: arm -> number of candidates, in the arms' order.
    """
    n = sum(int(k) for k in counts.values())
    views = SparseViews(np.zeros(n + 1, np.int64), np.zeros(0, np.int32),
                        np.zeros(0, np.float32), 1)
    return CandidateScores.layout(counts, views)


def warm_up() -> None:
    """Compile (or load from the cache) the kernels on a tiny input."""
    raycast.warm_up()
    grid = VoxelGrid(np.zeros(3), (2, 2, 2), 0.1)
    intr = CameraIntrinsics(2, 2, 1.0, 1.0, 0.5, 0.5)
    T = np.eye(4)
    T[:3, 3] = (0.1, 0.1, -0.5)
    scores = score_candidates(grid, {'a': T[None]}, intr, 2.0, 'oa', stride=1)
    m = np.zeros(grid.num_voxels, dtype=np.float32)
    merge_view(scores.views, m, 0)


def sparse_from_dense(rows: np.ndarray, criterion: str = 'oa') -> SparseViews:
    """SparseViews of (V, N) dense non-negative VI rows [bits] (tests, synthetic instances)."""
    rows = np.asarray(rows, dtype=np.float32)
    if rows.ndim != 2 or not np.all(np.isfinite(rows)) or np.any(rows < 0.0):
        raise ValueError(f'rows must be a finite non-negative (V, N) array, got shape '
                         f'{rows.shape}')
    # Compared in float64, as voxel_information's kernel compares: in float32 the threshold
    # would round down to float32(MIN_INFORMATION) < MIN_INFORMATION and keep that value.
    keep = rows.astype(np.float64) >= MIN_INFORMATION
    offsets = np.zeros(rows.shape[0] + 1, dtype=np.int64)
    np.cumsum(keep.sum(axis=1), out=offsets[1:])
    indices = np.nonzero(keep)[1].astype(np.int32)
    return SparseViews(offsets, indices, np.ascontiguousarray(rows[keep]), rows.shape[1],
                       criterion)


def scores_from_dense(per_arm: Mapping[str, np.ndarray], criterion: str = 'oa'
                      ) -> CandidateScores:
    """CandidateScores of dense VI: arm -> (k_i, N) rows, all arms over the same N voxels."""
    if not per_arm:
        raise ValueError('scores_from_dense needs at least one arm')
    rows = {a: np.atleast_2d(np.asarray(r, dtype=np.float32)) for a, r in per_arm.items()}
    if len({r.shape[1] for r in rows.values()}) != 1:
        raise ValueError('every arm must cover the same number of voxels')
    views = sparse_from_dense(np.concatenate(list(rows.values())), criterion)
    return CandidateScores.layout({a: len(r) for a, r in rows.items()}, views)
