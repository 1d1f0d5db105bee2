"""Exact information gain on tiny scenes, for checking the paper's theory (Sec. III).

The model is the paper's, made small enough to enumerate: ``n`` voxels with independent
Bernoulli occupancy priors, ``n_sensors`` sensors, each with a few candidate views, and a
noise-free observation model in which a view is a set of rays (ordered voxel indices, nearest
first) and each ray reveals the occupancy of its voxels up to and including the first occupied
one. Every one of the ``2 ** n`` occupancy configurations is enumerated, so expected
information gains are exact, not sampled.

Because an observation is a deterministic function of the occupancy ``X``, the mutual
information of a set of views ``A`` equals the entropy of its joint outcome,
``I(X; Y_A) = H(Y_A) - H(Y_A | X) = H(Y_A)``, which is also the expected entropy reduction
``H(X) - E[H(X | Y_A)]``. All entropies are in bits.

Views are addressed as ``(sensor, candidate)`` pairs; a joint action (the paper's ``s_t``)
is a tuple of candidate indices, one per sensor.
"""
from __future__ import annotations

from dataclasses import dataclass
import itertools
from typing import Iterable, Sequence

import numpy as np

View = tuple[int, int]  # (sensor, candidate)
Ray = tuple[int, ...]   # voxel indices along the ray, nearest first

MAX_VOXELS = 16  # 65,536 configurations: enumeration stays in milliseconds


def binary_entropy(p: np.ndarray | float) -> np.ndarray:
    """Elementwise H(p) = -p log2 p - (1 - p) log2 (1 - p) [bits]; 0 at p in {0, 1}."""
    p = np.asarray(p, dtype=np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        h = -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p))
    return np.where((p <= 0.0) | (p >= 1.0), 0.0, h)


def _partition_entropy(labels: np.ndarray, weights: np.ndarray) -> float:
    """Entropy [bits] of a discrete variable given per-configuration labels and weights.

    ``labels``: (M,) int64 outcome ids >= 0; ``weights``: (M,) float64 summing to 1.
    """
    mass = np.bincount(labels, weights=weights)
    mass = mass[mass > 0.0]
    return float(-(mass * np.log2(mass)).sum())


def _combine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Labels of the pair (a, b), renumbered densely from 0."""
    pair = a.astype(np.int64) * (int(b.max()) + 1) + b
    return np.unique(pair, return_inverse=True)[1].reshape(-1)


@dataclass(frozen=True, eq=False)
class RayModel:
    """A tiny multi-sensor scene with an exact, noise-free first-hit observation model.

    Attributes:
        priors: (n,) float64, P(X_v = 1) of each voxel, each in [0, 1].
        views: ``views[i][k]`` is the tuple of rays seen by sensor ``i`` from its candidate
            pose ``k``; every ray is a tuple of voxel indices in [0, n), nearest first.
    """

    priors: np.ndarray
    views: tuple[tuple[tuple[Ray, ...], ...], ...]

    def __post_init__(self) -> None:
        priors = np.asarray(self.priors, dtype=np.float64).reshape(-1)
        if not 1 <= priors.size <= MAX_VOXELS:
            raise ValueError(f'need 1..{MAX_VOXELS} voxels to enumerate, got {priors.size}')
        if not np.all((priors >= 0.0) & (priors <= 1.0)):
            raise ValueError(f'priors must lie in [0, 1], got {priors}')
        object.__setattr__(self, 'priors', priors)
        views = tuple(tuple(tuple(tuple(int(v) for v in ray) for ray in view)
                            for view in sensor) for sensor in self.views)
        if not views or any(len(sensor) == 0 for sensor in views):
            raise ValueError('need at least one sensor, each with at least one candidate view')
        for sensor in views:
            for view in sensor:
                for ray in view:
                    if len(ray) == 0 or len(set(ray)) != len(ray):
                        raise ValueError(f'a ray must be non-empty without repeats, got {ray}')
                    if min(ray) < 0 or max(ray) >= priors.size:
                        raise ValueError(f'ray {ray} leaves the voxels 0..{priors.size - 1}')
        object.__setattr__(self, 'views', views)
        configs = ((np.arange(2 ** priors.size)[:, None] >> np.arange(priors.size)) & 1)
        object.__setattr__(self, '_configs', configs.astype(np.uint8))
        probs = np.prod(np.where(configs == 1, priors, 1.0 - priors), axis=1)
        object.__setattr__(self, '_probs', probs)
        object.__setattr__(self, '_labels', {
            (i, k): self._view_labels(view)
            for i, sensor in enumerate(views) for k, view in enumerate(sensor)})

    # ---- structure ------------------------------------------------------------------
    @property
    def num_voxels(self) -> int:
        return int(self.priors.size)

    @property
    def num_sensors(self) -> int:
        return len(self.views)

    @property
    def configurations(self) -> np.ndarray:
        """(2**n, n) uint8: every occupancy configuration, row c has X_v = bit v of c."""
        return self._configs

    @property
    def probabilities(self) -> np.ndarray:
        """(2**n,) float64: prior probability of each configuration (sums to 1)."""
        return self._probs

    def all_views(self) -> list[View]:
        """Every (sensor, candidate) pair."""
        return [(i, k) for i, sensor in enumerate(self.views) for k in range(len(sensor))]

    def joint_actions(self) -> list[tuple[int, ...]]:
        """Every joint pose tuple (one candidate index per sensor): the paper's set S."""
        return list(itertools.product(*(range(len(sensor)) for sensor in self.views)))

    def action_views(self, action: Sequence[int]) -> list[View]:
        """The views that make up a joint action."""
        if len(action) != self.num_sensors:
            raise ValueError(f'a joint action needs {self.num_sensors} indices, got {action}')
        return [(i, int(k)) for i, k in enumerate(action)]

    # ---- observations ---------------------------------------------------------------
    def _view_labels(self, view: tuple[Ray, ...]) -> np.ndarray:
        """(2**n,) int64: an id of the view's outcome (first-hit depth of every ray)."""
        labels = np.zeros(len(self._configs), dtype=np.int64)
        for ray in view:
            occ = self._configs[:, list(ray)]
            # depth index of the first occupied voxel, len(ray) when the ray passes through
            first = np.where(occ.any(axis=1), occ.argmax(axis=1), len(ray))
            labels = labels * (len(ray) + 1) + first
        return np.unique(labels, return_inverse=True)[1].reshape(-1)

    def outcome_labels(self, views: Iterable[View]) -> np.ndarray:
        """(2**n,) int64 ids of the joint outcome of ``views``; 0 everywhere for no view."""
        labels = np.zeros(len(self._configs), dtype=np.int64)
        for view in views:
            labels = _combine(labels, self._labels[self._check_view(view)])
        return labels

    def revealed(self, views: Iterable[View]) -> np.ndarray:
        """(2**n, n) bool: which voxels' values the views reveal, per configuration."""
        out = np.zeros(self._configs.shape, dtype=bool)
        for view in views:
            i, k = self._check_view(view)
            for ray in self.views[i][k]:
                occ = self._configs[:, list(ray)].astype(bool)
                blocked_before = np.cumsum(occ, axis=1) - occ > 0
                out[:, list(ray)] |= ~blocked_before
        return out

    def _check_view(self, view: View) -> View:
        i, k = int(view[0]), int(view[1])
        if not (0 <= i < self.num_sensors and 0 <= k < len(self.views[i])):
            raise ValueError(f'no view (sensor {i}, candidate {k}) in this model')
        return i, k

    # ---- information ----------------------------------------------------------------
    def prior_entropy(self) -> float:
        """H(X) [bits] = sum of the voxels' binary entropies (independent priors)."""
        return float(binary_entropy(self.priors).sum())

    def information_gain(self, views: Iterable[View]) -> float:
        """I(X; Y_A) [bits] of a set (or sequence; repeats add nothing) of views."""
        return _partition_entropy(self.outcome_labels(views), self._probs)

    def expected_posterior_entropy(self, views: Iterable[View]) -> float:
        """E_Y[H(X | Y_A = y)] [bits], by conditioning the enumerated distribution.

        Computed independently of :meth:`information_gain` (from the posterior over
        configurations of each outcome), so ``H(X) - this`` checks it.
        """
        labels = self.outcome_labels(views)
        total = 0.0
        for y in np.unique(labels):
            p = self._probs[labels == y]
            mass = p.sum()
            if mass <= 0.0:
                continue
            q = p[p > 0.0] / mass
            total += mass * float(-(q * np.log2(q)).sum())
        return total

    def reveal_probability(self, views: Iterable[View]) -> np.ndarray:
        """(n,) float64: P(voxel v's value is revealed by at least one of the views)."""
        return self.revealed(views).T.astype(np.float64) @ self._probs

    def greedy_closed_loop_gain(self, horizon: int) -> float:
        """Expected I(X; Y) [bits] of the paper's closed-loop greedy policy (eq. 3).

        At every step the policy picks the joint action with the largest expected immediate
        gain given the outcomes seen so far (ties: the first in :meth:`joint_actions` order),
        then branches on the outcome; the value is averaged over all configurations.
        """
        self._check_horizon(horizon)
        actions = self.joint_actions()
        action_labels = [self.outcome_labels(self.action_views(a)) for a in actions]

        def value(cell: np.ndarray, steps: int) -> float:
            if steps == 0:
                return 0.0
            weights = self._probs * cell
            mass = weights.sum()
            if mass <= 0.0:
                return 0.0
            weights = weights / mass
            gains = [_partition_entropy(lab, weights) for lab in action_labels]
            best = int(np.argmax(gains))
            labels = action_labels[best]
            total = gains[best]
            for y in np.unique(labels[cell]):
                sub = cell & (labels == y)
                total += weights[sub].sum() * value(sub, steps - 1)
            return total

        return value(self._probs > 0.0, horizon)

    def optimal_closed_loop_gain(self, horizon: int) -> float:
        """Expected I(X; Y) [bits] of the best closed-loop policy, by exhaustive search."""
        self._check_horizon(horizon)
        action_labels = [self.outcome_labels(self.action_views(a))
                         for a in self.joint_actions()]
        memo: dict[tuple[bytes, int], float] = {}

        def value(cell: np.ndarray, steps: int) -> float:
            if steps == 0:
                return 0.0
            key = (np.packbits(cell).tobytes(), steps)
            if key in memo:
                return memo[key]
            weights = self._probs * cell
            mass = weights.sum()
            best = 0.0
            if mass > 0.0:
                weights = weights / mass
                for labels in action_labels:
                    total = _partition_entropy(labels, weights)
                    for y in np.unique(labels[cell]):
                        sub = cell & (labels == y)
                        total += weights[sub].sum() * value(sub, steps - 1)
                    best = max(best, total)
            memo[key] = best
            return best

        return value(self._probs > 0.0, horizon)

    def best_open_loop(self, horizon: int) -> tuple[float, tuple[tuple[int, ...], ...]]:
        """The best open-loop sequence of ``horizon`` joint actions and its I(X; Y) [bits].

        The gain of a sequence depends only on its multiset of actions, so multisets are
        enumerated (ties: the first found). Each is evaluated as
        ``sum_v P(v revealed) H(X_v)``, which equals :meth:`information_gain` here: the
        outcome fixes the revealed voxels' values, and which voxels are revealed depends only
        on those values, so the posterior of every other voxel is its prior. (Tests check the
        identity.) With the revealed sets as bit masks per configuration, a multiset costs a
        few array ORs instead of an outcome partition.
        """
        self._check_horizon(horizon)
        actions = self.joint_actions()
        masks = [self._reveal_bits(self.action_views(a)) for a in actions]
        table = self._revealed_entropy_table()
        best_gain, best_seq = -1.0, ()
        for combo in itertools.combinations_with_replacement(range(len(actions)), horizon):
            bits = masks[combo[0]]
            for a in combo[1:]:
                bits = bits | masks[a]
            gain = float(self._probs @ table[bits])
            if gain > best_gain + 1e-12:
                best_gain, best_seq = gain, tuple(actions[a] for a in combo)
        return best_gain, best_seq

    def _reveal_bits(self, views: Iterable[View]) -> np.ndarray:
        """(2**n,) int64: bit v set where the views reveal voxel v, per configuration."""
        return self.revealed(views).astype(np.int64) @ (np.int64(1) << np.arange(
            self.num_voxels, dtype=np.int64))

    def _revealed_entropy_table(self) -> np.ndarray:
        """(2**n,) float64: for each voxel bit mask, the prior entropy of the voxels in it."""
        if not hasattr(self, '_table'):
            bits = (np.arange(2 ** self.num_voxels)[:, None] >> np.arange(self.num_voxels)) & 1
            object.__setattr__(self, '_table', bits @ binary_entropy(self.priors))
        return self._table

    @staticmethod
    def _check_horizon(horizon: int) -> None:
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f'horizon must be a positive integer, got {horizon!r}')

    # ---- the paper's planning scores on this model ----------------------------------
    def visibility(self, view: View) -> np.ndarray:
        """(n,) float64 p_vis of each voxel from one view, 0 where the view has no ray.

        On a ray, p_vis of a voxel is the product of the free probabilities (1 - p) of the
        voxels in front of it (the occlusion-aware criterion, eq. 5). A voxel on several rays
        of the view takes its largest p_vis.
        """
        i, k = self._check_view(view)
        vis = np.zeros(self.num_voxels)
        for ray in self.views[i][k]:
            free = 1.0 - self.priors[list(ray)]
            in_front = np.concatenate([[1.0], np.cumprod(free)[:-1]])
            vis[list(ray)] = np.maximum(vis[list(ray)], in_front)
        return vis

    def occlusion_aware_score(self, views: Sequence[View], joint: bool) -> float:
        """G_OA (``joint``, eq. 7: per voxel the best sensor) or the sum of F_OA (eq. 6).

        Both in bits, on this model's priors: sum over voxels of p_vis * H(X_v), with p_vis
        maximised over the views (joint) or summed over them (independent scores added).
        """
        vis = np.array([self.visibility(v) for v in views])
        h = binary_entropy(self.priors)
        per_voxel = vis.max(axis=0) if joint else vis.sum(axis=0)
        return float((per_voxel * h).sum())


def random_model(rng: np.random.Generator, num_voxels: int = 6, num_sensors: int = 2,
                 candidates: int = 3, rays_per_view: tuple[int, int] = (1, 3),
                 ray_length: tuple[int, int] = (1, 3),
                 prior_range: tuple[float, float] = (0.1, 0.9),
                 disjoint_rays: bool = False) -> RayModel:
    """A random :class:`RayModel`: uniform priors, rays of random voxels in random order.

    Ranges are inclusive ``(low, high)``; all randomness comes from ``rng``. With
    ``disjoint_rays`` the rays of one view share no voxel (as diverging camera rays in a
    grid mostly do), so a voxel's p_vis from a view is that of its one ray.
    """
    if num_voxels < max(ray_length) or min(ray_length) < 1:
        raise ValueError(f'ray lengths {ray_length} need 1..{num_voxels} voxels')
    if min(rays_per_view) < 1 or candidates < 1 or num_sensors < 1:
        raise ValueError('need >= 1 sensor, candidate and ray per view')
    priors = rng.uniform(prior_range[0], prior_range[1], size=num_voxels)
    views = []
    for _ in range(num_sensors):
        sensor = []
        for _ in range(candidates):
            n_rays = int(rng.integers(rays_per_view[0], rays_per_view[1] + 1))
            rays = []
            order, used = rng.permutation(num_voxels), 0
            for _ in range(n_rays):
                length = int(rng.integers(ray_length[0], ray_length[1] + 1))
                if not disjoint_rays:
                    order, used = rng.permutation(num_voxels), 0
                elif used + length > num_voxels:
                    break
                rays.append(tuple(int(v) for v in order[used:used + length]))
                used += length
            sensor.append(tuple(rays))
        views.append(tuple(sensor))
    return RayModel(priors, tuple(views))
