"""Pinhole depth-camera intrinsics."""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Rectified pinhole intrinsics of a depth image.

    Pixel (u, v) with depth z [m] back-projects to ``((u - cx) z / fx, (v - cy) z / fy, z)`` in
    the optical frame; (u, v) are pixel-centre coordinates (0 at the centre of the first pixel).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f'image size must be positive, got {self.width}x{self.height}')
        for name in ('fx', 'fy', 'cx', 'cy'):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f'{name} must be finite, got {v!r}')
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f'focal lengths must be positive, got fx={self.fx}, fy={self.fy}')

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float
                 ) -> 'CameraIntrinsics':
        """Intrinsics with the principal point at the image centre and the given field of view."""
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        fy = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        return cls(width, height, fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_matrix(cls, width: int, height: int, K) -> 'CameraIntrinsics':
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        return cls(int(width), int(height), float(K[0, 0]), float(K[1, 1]),
                   float(K[0, 2]), float(K[1, 2]))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


# The D435 depth stream at 848x480 with its nominal 87 x 58 degree field of view.
D435_848x480 = CameraIntrinsics.from_fov(848, 480, 87.0, 58.0)
