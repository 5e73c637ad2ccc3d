"""The simulated cell's overhead camera: a pinhole with intrinsics and a pose over the table.

The real cell looks at the table with a Basler acA4096-30uc behind an 8 mm lens, cropped
to a square and resized to 1280 × 1280 (paper, Sec. V-B-1): about 50° of field of view
from 1–1.5 m above the table, tilted a little towards the robot. ``Camera`` holds that
geometry independently of the image size, so one camera renders at 640² and 1280² alike.
Pixel coordinates follow the dataset's convention (docs/DATASET.md, docs/API.md): origin at the
top-left corner, x right, y down, the centre of pixel (column c, row r) at (c, r).
Table-frame units are metres (x right, y away from the robot, z up), as in devices.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pydantic import BaseModel, Field

NEAR_M = 0.05  # clipping planes of the rasteriser; the table is never nearer than this
FAR_M = 20.0


class CameraJitter(BaseModel):
    """How far a camera may be moved from its nominal pose between images."""

    position_m: float = Field(0.02, ge=0, description="Standard deviation of the eye position")
    target_m: float = Field(0.02, ge=0, description="Standard deviation of the look-at point")
    roll_deg: float = Field(1.5, ge=0, description="Standard deviation of the roll")
    fov_deg: float = Field(1.0, ge=0, description="Standard deviation of the field of view")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from ``eye`` at ``target`` (both in the table frame).

    ``fov_deg`` is the horizontal (and vertical: the image is square) field of view;
    ``roll_deg`` turns the image about the optical axis. ``up`` is the table direction
    that appears upwards in the image: +y by default, so that seen from above the table's x
    runs right and y up (a right-handed table frame with z up cannot look otherwise).
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float = 50.0
    roll_deg: float = 0.0
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def __post_init__(self) -> None:
        if not 1.0 < self.fov_deg < 170.0:
            raise ValueError(f"camera field of view {self.fov_deg}° is outside (1°, 170°)")
        forward = np.subtract(self.target, self.eye)
        if np.linalg.norm(forward) < 1e-6:
            raise ValueError("camera eye and target coincide")

    # --- geometry ---------------------------------------------------------------------
    def rotation(self) -> np.ndarray:
        """World-to-camera rotation (3, 3): rows are the camera's x (right), y (down), z (forward)."""
        forward = np.subtract(self.target, self.eye).astype(float)
        forward /= np.linalg.norm(forward)
        up = np.asarray(self.up, dtype=float)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-6:  # looking along ``up``: pick any perpendicular
            right = np.cross(forward, [1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        r = math.radians(self.roll_deg)
        c, s = math.cos(r), math.sin(r)
        right, down = c * right + s * down, -s * right + c * down
        return np.stack([right, down, forward])

    def focal_px(self, imgsz: int) -> float:
        return 0.5 * imgsz / math.tan(math.radians(self.fov_deg) / 2)

    def intrinsics(self, imgsz: int) -> np.ndarray:
        """K (3, 3) for a square image of ``imgsz`` pixels, principal point at the centre."""
        f = self.focal_px(imgsz)
        c = (imgsz - 1) / 2
        return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Table-frame points (N, 3) in camera coordinates (N, 3), z along the optical axis."""
        return (np.asarray(points, dtype=float) - np.asarray(self.eye)) @ self.rotation().T

    def project(self, points: np.ndarray, imgsz: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and depth along the optical axis (N,) of table points."""
        pc = self.to_camera(points)
        z = pc[:, 2]
        if np.any(z < NEAR_M):
            raise ValueError("a point lies behind the camera or nearer than its near plane")
        k = self.intrinsics(imgsz)
        uv = pc[:, :2] / z[:, None] * k[0, 0] + k[:2, 2]
        return uv, z

    def clip_coordinates(self, points: np.ndarray, imgsz: int) -> np.ndarray:
        """Homogeneous clip coordinates (N, 4) for an OpenGL rasteriser.

        x, y map pixel coordinates to normalised device coordinates (y flipped: OpenGL's
        rows run bottom-up); z is the standard perspective depth between NEAR_M and FAR_M;
        w is the depth along the optical axis, so interpolation is perspective-correct.
        """
        pc = self.to_camera(points)
        k = self.intrinsics(imgsz)
        f, c = k[0, 0], k[0, 2]
        z = pc[:, 2]
        # pixel u (centre of pixel c at c) -> window coordinate u + 0.5 -> ndc 2(u + 0.5)/W - 1
        x = (2 * (f * pc[:, 0] + (c + 0.5) * z) / imgsz) - z
        y = z - (2 * (f * pc[:, 1] + (c + 0.5) * z) / imgsz)
        a = (FAR_M + NEAR_M) / (FAR_M - NEAR_M)
        b = -2 * FAR_M * NEAR_M / (FAR_M - NEAR_M)
        return np.stack([x, y, a * z + b, z], axis=1)

    def pixel_rays(self, imgsz: int) -> np.ndarray:
        """Unit ray directions (imgsz, imgsz, 3) in the table frame through every pixel centre."""
        k = self.intrinsics(imgsz)
        grid = (np.arange(imgsz) - k[0, 2]) / k[0, 0]
        dirs = np.empty((imgsz, imgsz, 3))
        dirs[..., 0] = grid[None, :]
        dirs[..., 1] = grid[:, None]
        dirs[..., 2] = 1.0
        dirs = dirs @ self.rotation()  # camera -> table frame (R is orthonormal)
        return dirs / np.linalg.norm(dirs, axis=2, keepdims=True)

    # --- variations -----------------------------------------------------------------
    def jittered(self, rng: np.random.Generator, jitter: CameraJitter) -> Camera:
        """The same camera nudged by ``jitter`` (a mounted camera moves a little between shots)."""
        return replace(
            self,
            eye=tuple(np.add(self.eye, rng.normal(0, jitter.position_m, 3)).tolist()),
            target=tuple(np.add(self.target, [*rng.normal(0, jitter.target_m, 2), 0.0]).tolist()),
            roll_deg=self.roll_deg + float(rng.normal(0, jitter.roll_deg)),
            fov_deg=self.fov_deg + float(rng.normal(0, jitter.fov_deg)),
        )


def overhead_camera(
    target_xy: tuple[float, float],
    height_m: float = 1.3,
    tilt_deg: float = 15.0,
    yaw_deg: float = 0.0,
    view_width_m: float = 1.2,
    roll_deg: float = 0.0,
) -> Camera:
    """A camera ``height_m`` above the table looking at ``target_xy``, tilted by ``tilt_deg``.

    The eye sits on the robot's side of the target (towards -y, turned by ``yaw_deg``), so
    the far side of the table appears at the top of the image and a little smaller, as in
    the real cell's photographs; the field of view is chosen so that the table at the
    target spans ``view_width_m`` across the image.
    """
    if height_m <= NEAR_M:
        raise ValueError(f"camera height {height_m} m is below the near plane")
    if not 0.0 <= tilt_deg < 80.0:
        raise ValueError(f"camera tilt {tilt_deg}° is outside [0°, 80°)")
    t, y = math.radians(tilt_deg), math.radians(yaw_deg)
    back = height_m * math.tan(t)
    eye = (target_xy[0] + back * math.sin(y), target_xy[1] - back * math.cos(y), height_m)
    distance = height_m / math.cos(t)
    fov = 2 * math.degrees(math.atan(view_width_m / 2 / distance))
    up = (-math.sin(y), math.cos(y), 0.0)
    return Camera(
        eye=eye, target=(target_xy[0], target_xy[1], 0.0), fov_deg=fov, roll_deg=roll_deg, up=up
    )
