"""ROS-free bookkeeping of the mapping node: camera pose histories (pairing a frame with the
pose at its stamp, deciding whether the arm had settled), capture requests, map file names.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nbv_mapping.geometry import pose_distance


class PoseHistory:
    """The recent camera poses of one arm, by stamp [ns].

    Args:
        keep: [s] how far back poses are kept (relative to the newest stamp).
    """

    def __init__(self, keep: float) -> None:
        self.keep_ns = int(keep * 1e9)
        self._poses: deque[tuple[int, np.ndarray]] = deque()

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def newest_stamp(self) -> int | None:
        return self._poses[-1][0] if self._poses else None

    def add(self, stamp_ns: int, T: np.ndarray) -> None:
        """Insert a pose (stamps may arrive out of order); drop those older than ``keep``."""
        if self._poses and stamp_ns < self._poses[-1][0]:
            items = sorted([*self._poses, (stamp_ns, T)], key=lambda p: p[0])
            self._poses = deque(items)
        else:
            self._poses.append((stamp_ns, T))
        horizon = self._poses[-1][0] - self.keep_ns
        while self._poses and self._poses[0][0] < horizon:
            self._poses.popleft()

    def nearest(self, stamp_ns: int, tolerance_ns: int) -> tuple[int, np.ndarray] | None:
        """The pose whose stamp is nearest ``stamp_ns``, if within ``tolerance_ns``."""
        best = None
        for s, T in self._poses:
            d = abs(s - stamp_ns)
            if d <= tolerance_ns and (best is None or d < best[0]):
                best = (d, s, T)
        return None if best is None else (best[1], best[2])

    def settled(self, stamp_ns: int, T: np.ndarray, settle_ns: int, position_tolerance: float,
                angle_tolerance: float) -> bool:
        """Whether the arm stood within tolerance of ``T`` for ``settle_ns`` up to ``stamp_ns``.

        The poses up to the stamp are walked back from the newest: the run of poses within
        tolerance of ``T`` must reach back ``settle_ns`` (a pose outside it ends the run; the
        history's start ends it too, so a node that just started waits the settle time).
        """
        if settle_ns <= 0:
            return True
        earliest = None
        for s, P in reversed(self._poses):
            if s > stamp_ns:
                continue
            if not isinstance(P, np.ndarray):  # an unreadable pose: the arm's state unknown
                break
            dt, da = pose_distance(T, P)
            if dt > position_tolerance or da > angle_tolerance:
                break
            earliest = s
            if stamp_ns - earliest >= settle_ns:
                return True
        return False


@dataclass
class CaptureRequest:
    """One ``/nbv/capture`` call in flight: the arms still to fuse, what came of the others."""

    arms: tuple[str, ...]
    after_ns: int                       # frames stamped after this count
    deadline: float                     # [s] on the node's steady clock
    fused: list[str] = field(default_factory=list)
    revision: int = 0
    why: dict[str, str] = field(default_factory=dict)   # per waiting arm, latest obstacle

    @property
    def waiting(self) -> list[str]:
        return [a for a in self.arms if a not in self.fused]

    @property
    def done(self) -> bool:
        return not self.waiting


MAP_SUFFIXES = ('.npz', '.ply', '.bt')
# File systems take names of up to 255 bytes; a saved map's temporary name adds a few.
MAX_NAME_BYTES = 200


def map_path(directory: str | Path, name: str) -> Path:
    """Where ``/nbv/save_map`` writes map ``name``: a plain file name inside ``directory``.

    ``name`` may end in .npz (the default, added when there is no suffix), .ply (occupied
    voxels) or .bt (OctoMap). Raises ValueError for an empty name, one longer than
    MAX_NAME_BYTES (UTF-8), a path separator, '..',
    a leading dot, another suffix, or a path that would resolve outside ``directory``.
    """
    if not name or not name.strip():
        raise ValueError('the map name is empty')
    if len(name.encode('utf-8', 'surrogatepass')) > MAX_NAME_BYTES:
        raise ValueError(f'map name {name[:32]!r}... is longer than {MAX_NAME_BYTES} bytes')
    if '/' in name or '\\' in name or '\0' in name:
        raise ValueError(f'map name {name!r} contains a path separator; give a file name')
    if '..' in name:
        raise ValueError(f"map name {name!r} contains '..'")
    if name.startswith('.'):
        raise ValueError(f'map name {name!r} starts with a dot')
    suffix = Path(name).suffix.lower()
    if not suffix:
        name, suffix = name + '.npz', '.npz'
    if suffix not in MAP_SUFFIXES:
        raise ValueError(f'map name {name!r}: the suffix must be one of '
                         f'{", ".join(MAP_SUFFIXES)} (or none: .npz)')
    base = Path(directory).expanduser().resolve()
    path = (base / name).resolve()
    if path.parent != base:
        raise ValueError(f'map name {name!r} resolves outside the map directory {base}')
    return path
