"""When an arm counts as arrived: within tolerance of its target, and settled there.

The interface's rule: the camera pose lies within the position and angle tolerance of the
target and has stayed within it for the settle time. ROS-free: the dispatcher feeds it poses
with their receipt times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbv_mapping.geometry import pose_distance


@dataclass
class ArrivalTracker:
    """Tracks one arm's approach to one target pose.

    Attributes:
        target: (4, 4) float64 T_world_cam the arm was sent to.
        position_tolerance: [m]; angle_tolerance: [rad]; settle_time: [s].
    """

    target: np.ndarray
    position_tolerance: float
    angle_tolerance: float
    settle_time: float
    inside_since: float | None = None
    last_distance: tuple[float, float] | None = None
    last_seen: float | None = None

    def update(self, T_world_cam: np.ndarray, now: float) -> bool:
        """Feed the arm's camera pose at time ``now`` [s]; True once arrived and settled."""
        dist = pose_distance(self.target, T_world_cam)
        self.last_distance = dist
        self.last_seen = now
        if dist[0] <= self.position_tolerance and dist[1] <= self.angle_tolerance:
            if self.inside_since is None:
                self.inside_since = now
        else:
            # Leaving the tolerance restarts the settle time: the arm was passing through.
            self.inside_since = None
        return self.arrived(now)

    def arrived(self, now: float) -> bool:
        return self.inside_since is not None and now - self.inside_since >= self.settle_time

    def describe(self) -> str:
        """Where the arm was last seen relative to the target, for error messages."""
        if self.last_distance is None:
            return 'no camera pose received'
        dt, da = self.last_distance
        return f'last seen {dt * 1000:.1f} mm and {np.degrees(da):.2f} deg from the target'
