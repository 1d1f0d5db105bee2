"""Volumetric information of candidate views: VE and OA per voxel, F per view, G per view tuple.

Per voxel v seen by view s (Lauri et al., eqs. 4-7, H in bits):

- ``ve``: VE(v, s) = H(X_v) for v in V_s (eq. 4);
- ``oa``: OA(v, s) = p_vis(v) H(X_v) with p_vis the product of (1 - p_u) over the voxels u
  before v on the ray (eq. 5, with the visibility of Delmerico et al. 2018);
- ``oa_legacy``: the same with the product of p_u, as the paper's sentence and
  rpg_ig_active_reconstruction compute it. Kept only to reproduce that behaviour: it rewards
  looking through occupied voxels.

F(X, s) = sum over v of VI(v, s) (eq. 6); G(X, (s^1..s^n)) = sum over v of max_i VI(v, s^i)
(eq. 7). G is evaluated incrementally: with m the voxelwise max of the views taken so far,
the gain of one more view j is ``sum over v in V_j of max(0, VI_j(v) - m(v))``, so a tuple's G is
F of its first view plus the gains of the others in turn.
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
from nbv_planner.candidates import as_candidate_array
from nbv_planner.raycast import ViewCasts, cast_views, occupancy_probability

CRITERIA = ('oa', 've', 'oa_legacy')

# VI below this [bits] is left out of the sparse vectors: at most N * 1e-9 bits per view (0.0005
# bits on the 1 cm default cell). It lets OA rays stop once their visibility falls below it
# (H <= 1 bit, so such voxels could only add less), which makes OA casts several times shorter
# with identical kept values.
MIN_INFORMATION = 1e-9


@dataclass(frozen=True)
class SparseViews:
    """Per-view volumetric information as sparse vectors over the grid, concatenated.

    Attributes:
        offsets: (V + 1,) int64; view j owns entries ``offsets[j]:offsets[j + 1]``.
        indices: (M,) int32 flat voxel indices (VoxelMap order), ascending within a view.
        values: (M,) float32 VI [bits] >= MIN_INFORMATION (smaller values are left out).
        num_voxels: N, voxels in the grid.
        criterion: the criterion the values were computed with.
    """

    offsets: np.ndarray
    indices: np.ndarray
    values: np.ndarray
    num_voxels: int
    criterion: str

    @property
    def num_views(self) -> int:
        return len(self.offsets) - 1

    def view(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, values) of view j (no copy)."""
        a, b = int(self.offsets[j]), int(self.offsets[j + 1])
        return self.indices[a:b], self.values[a:b]

    def dense(self, j: int) -> np.ndarray:
        """(N,) float32 VI of view j, 0 outside V_j."""
        out = np.zeros(self.num_voxels, dtype=np.float32)
        idx, val = self.view(j)
        out[idx] = val
        return out


def entropy_bits(p: np.ndarray) -> np.ndarray:
    """Binary entropy H(p) [bits] of occupancy probabilities, elementwise -> float32.

    H(0) = H(1) = 0.
    """
    p = np.asarray(p, dtype=np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        h = -p * np.log2(p) - (1.0 - p) * np.log2(1.0 - p)
    return np.where((p <= 0.0) | (p >= 1.0), 0.0, h).astype(np.float32)


def voxel_information(casts: ViewCasts, entropy: np.ndarray, criterion: str) -> SparseViews:
    """VI of every (view, crossed voxel) of ``casts``, given (N,) float32 entropies [bits].

    ``oa_legacy`` needs casts made with ``legacy=True``; ``ve`` and ``oa`` need plain ones.
    """
    check_criterion(criterion)
    if (criterion == 'oa_legacy') != casts.legacy:
        raise ValueError(f'criterion {criterion!r} needs casts with legacy={not casts.legacy}')
    entropy = np.asarray(entropy, dtype=np.float32).reshape(-1)
    if entropy.size != casts.num_voxels:
        raise ValueError(f'entropy holds {entropy.size} values, the grid {casts.num_voxels}')
    scale = 0 if criterion == 've' else 1
    counts = _count_informative(casts.offsets, casts.indices, casts.p_vis, entropy, scale,
                                MIN_INFORMATION)
    offsets = np.zeros(casts.num_views + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    indices = np.empty(int(offsets[-1]), dtype=np.int32)
    values = np.empty(int(offsets[-1]), dtype=np.float32)
    _fill_informative(casts.offsets, casts.indices, casts.p_vis, entropy, scale,
                      MIN_INFORMATION, offsets, indices, values)
    return SparseViews(offsets, indices, values, casts.num_voxels, criterion)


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


def check_criterion(criterion: str) -> None:
    if criterion not in CRITERIA:
        raise ValueError(f'criterion must be one of {", ".join(CRITERIA)}, got {criterion!r}')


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

    Attributes:
        arms: arm names, in the order their views are stored.
        first_view: arm -> id of its pose 0 in ``views``; its poses are consecutive.
        counts: arm -> number of candidates k_i.
        views: the sparse VI of all candidates of all arms.
        gains: arm -> (k_i,) float64 F of each candidate [bits].
        criterion: 've', 'oa' or 'oa_legacy'.
        strides: arm -> (k_i,) int32 pixel strides used.
        timings: seconds spent: 'cast', 'information'.
        map_revision: revision of the grid scored.
    """

    arms: tuple[str, ...]
    first_view: dict[str, int]
    counts: dict[str, int]
    views: SparseViews
    gains: dict[str, np.ndarray]
    criterion: str
    strides: dict[str, np.ndarray]
    timings: dict[str, float] = field(default_factory=dict)
    map_revision: int = 0

    def view_ids(self, arm: str) -> np.ndarray:
        """(k_i,) int64 ids in ``views`` of the arm's candidates, by pose index."""
        return self.first_view[arm] + np.arange(self.counts[arm], dtype=np.int64)


class CrossedSetCache:
    """The crossed voxel sets V_s of candidate views, which VE needs and no map changes.

    V_s depends only on the grid's geometry, the poses, the camera, the range and the stride,
    so VE on a new map revision needs no ray casting once the sets are known. Keeps the
    ``max_entries`` most recent candidate configurations.
    """

    def __init__(self, max_entries: int = 4) -> None:
        self.max_entries = int(max_entries)
        self._entries: dict[tuple, ViewCasts] = {}

    @staticmethod
    def key(grid: VoxelGrid, poses: np.ndarray, intrinsics: CameraIntrinsics,
            max_range: float, stride) -> tuple:
        digest = hashlib.sha1(np.ascontiguousarray(poses, dtype=np.float64).tobytes())
        return (grid.origin.tobytes(), tuple(grid.size), float(grid.resolution),
                digest.hexdigest(), intrinsics, float(max_range),
                None if stride is None else np.asarray(stride).tobytes())

    def get(self, key: tuple) -> ViewCasts | None:
        return self._entries.get(key)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: tuple) -> bool:
        return key in self._entries

    def put(self, key: tuple, casts: ViewCasts) -> None:
        self._entries.pop(key, None)
        self._entries[key] = casts
        while len(self._entries) > self.max_entries:
            self._entries.pop(next(iter(self._entries)))


def score_candidates(grid: VoxelGrid, candidates: Mapping[str, np.ndarray],
                     intrinsics: CameraIntrinsics, max_range: float, criterion: str = 'oa',
                     stride: int | None = None,
                     crossed_sets: CrossedSetCache | None = None) -> CandidateScores:
    """Cast and score every candidate of every arm on ``grid`` (all views in one parallel cast).

    Args:
        candidates: arm -> (k_i, 4, 4) float64 T_world_cam, k_i >= 1.
        stride: pixel stride; None = full density (:func:`raycast.default_stride` per view).
        crossed_sets: where VE keeps and finds the views' crossed sets (None: cast anew).
    """
    check_criterion(criterion)
    if not candidates:
        raise ValueError('score_candidates needs at least one arm with candidates')
    arms = tuple(candidates)
    sets = [as_candidate_array(candidates[a]) for a in arms]
    poses = np.concatenate(sets)
    t0 = time.perf_counter()
    prob = occupancy_probability(grid)
    key = casts = None
    if criterion == 've' and crossed_sets is not None:
        key = crossed_sets.key(grid, poses, intrinsics, max_range, stride)
        casts = crossed_sets.get(key)
    if casts is None:
        casts = cast_views(grid, poses, intrinsics, max_range, stride,
                           legacy=criterion == 'oa_legacy', probability=prob,
                           min_visibility=0.0 if criterion == 've' else MIN_INFORMATION)
        if key is not None:
            crossed_sets.put(key, casts)
    t1 = time.perf_counter()
    views = voxel_information(casts, entropy_bits(prob), criterion)
    f = view_gains(views)
    t2 = time.perf_counter()
    first, counts, gains, strides = {}, {}, {}, {}
    start = 0
    for arm, s in zip(arms, sets):
        first[arm], counts[arm] = start, len(s)
        gains[arm] = f[start:start + len(s)].copy()
        strides[arm] = casts.strides[start:start + len(s)].copy()
        start += len(s)
    return CandidateScores(arms, first, counts, views, gains, criterion, strides,
                           {'cast': t1 - t0, 'information': t2 - t1}, int(grid.revision))


def warm_up() -> None:
    """Compile (or load from the cache) the kernels on a tiny input."""
    from nbv_planner import raycast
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
    keep = rows >= MIN_INFORMATION
    offsets = np.zeros(rows.shape[0] + 1, dtype=np.int64)
    np.cumsum(keep.sum(axis=1), out=offsets[1:])
    indices = np.nonzero(keep)[1].astype(np.int32)
    return SparseViews(offsets, indices, np.ascontiguousarray(rows[keep]), rows.shape[1],
                       criterion)


def scores_from_dense(per_arm: Mapping[str, np.ndarray], criterion: str = 'oa'
                      ) -> CandidateScores:
    """CandidateScores of dense VI: arm -> (k_i, N) rows, all arms over the same N voxels."""
    arms = tuple(per_arm)
    if not arms:
        raise ValueError('scores_from_dense needs at least one arm')
    rows = [np.atleast_2d(np.asarray(per_arm[a], dtype=np.float32)) for a in arms]
    if len({r.shape[1] for r in rows}) != 1:
        raise ValueError('every arm must cover the same number of voxels')
    views = sparse_from_dense(np.concatenate(rows), criterion)
    f = view_gains(views)
    first, counts, gains, strides = {}, {}, {}, {}
    start = 0
    for arm, r in zip(arms, rows):
        first[arm], counts[arm] = start, len(r)
        gains[arm] = f[start:start + len(r)].copy()
        strides[arm] = np.zeros(len(r), dtype=np.int32)
        start += len(r)
    return CandidateScores(arms, first, counts, views, gains, criterion, strides)
