"""Pinhole camera on the vehicle, and plane homographies (pure numpy).

Frames (all right-handed):

* world: NED -- x north, y east, z down (m); the seabed is the plane z = seabed depth.
* body: x forward, y starboard (right), z down; attitude is ZYX Euler (yaw, pitch, roll):
  ``R_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` maps body vectors to world. Yaw is positive
  clockwise seen from above (north -> east), pitch positive nose up, roll positive starboard down.
* camera (OpenCV): x image right, y image down, z along the optical axis. The optical axis is
  the body's down axis tilted forward by ``tilt`` (0 = nadir), so the top of the image looks
  ahead and image right is starboard. The camera sits at the vehicle origin.

Pixel centres are at integer coordinates; ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``,
``f = (W / 2) / tan(hfov / 2)`` (square pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def rot_nb(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Body -> world rotation matrices, shape (N, 3, 3), for arrays of Euler angles (rad)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    r = np.empty(np.shape(yaw) + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    hfov_rad: float
    tilt_rad: float

    @property
    def f(self) -> float:
        return (self.width / 2.0) / math.tan(self.hfov_rad / 2.0)

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan((self.height / 2.0) / self.f)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.f, 0.0, (self.width - 1) / 2.0], [0.0, self.f, (self.height - 1) / 2.0], [0, 0, 1.0]])

    @property
    def R_bc(self) -> np.ndarray:
        """Camera -> body rotation (columns: camera x, y, z axes in body coordinates)."""
        t = self.tilt_rad
        return np.array([[0.0, -math.cos(t), math.sin(t)], [1.0, 0.0, 0.0], [0.0, math.sin(t), math.cos(t)]])

    def rot_cw(self, r_nb: np.ndarray) -> np.ndarray:
        """World -> camera rotations (N, 3, 3)."""
        return np.einsum("ji,njk->nik", self.R_bc, np.swapaxes(r_nb, -1, -2))

    def plane_to_image(self, r_nb: np.ndarray, pos: np.ndarray, plane_z: float | np.ndarray) -> np.ndarray:
        """Homographies (N, 3, 3) mapping world plane points (x, y, 1) at depth ``plane_z`` to pixels.

        ``pos`` is the camera position (N, 3) in NED.
        """
        r_cw = self.rot_cw(r_nb)
        n = r_cw.shape[0]
        m = np.zeros((n, 3, 3))
        m[:, 0, 0] = 1.0
        m[:, 1, 1] = 1.0
        m[:, 0, 2] = -pos[:, 0]
        m[:, 1, 2] = -pos[:, 1]
        m[:, 2, 2] = np.asarray(plane_z) - pos[:, 2]
        return np.einsum("ij,njk,nkl->nil", self.K, r_cw, m)

    def pixel_rays(self, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
        """Unit ray directions in camera coordinates for pixel coordinate arrays, shape (..., 3)."""
        d = np.stack([(us - self.K[0, 2]) / self.f, (vs - self.K[1, 2]) / self.f, np.ones_like(us)], -1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply homographies (N, 3, 3) to points (N, P, 2) (or one (3, 3) to (P, 2)); returns (..., 2)."""
    x, y = pts[..., 0], pts[..., 1]
    c = [[h[..., i, j][..., None] for j in range(3)] for i in range(3)]
    w = c[2][0] * x + c[2][1] * y + c[2][2]
    return np.stack([(c[0][0] * x + c[0][1] * y + c[0][2]) / w, (c[1][0] * x + c[1][1] * y + c[1][2]) / w], -1)
