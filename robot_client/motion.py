"""Motion primitives as pure functions from a plan to a sampled trajectory.

Every primitive of the paper's cell (Sec. V-A: Grasp&Fling after FlingBot, and
Randomize) is planned here as positions of the two tool points sampled at the arms'
controller cycle, built from fifth-order polynomial segments; the numbers come from
``robot_client.params``. Nothing here talks to a device: executing a trajectory is the
cell's job, and every trajectory passes ``robot_client.safety.check_plan`` first. The
closed-loop stretch is a pure step function so that the real cell and the simulated cell
drive it with their own force readings.

Frame: the table frame of ``robot_client.devices`` (metres; x right, y away from the
robot base line, z up). "Forward" in the fling is +y unless a plan says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field

from robot_client.params import FlingParams, PrimitiveParams, RandomizeParams

FORWARD = np.array([0.0, 1.0, 0.0])

# A quintic rest-to-rest segment of length h and duration T peaks at 15/8 * h / T.
_QUINTIC_PEAK_SPEED_FACTOR = 15.0 / 8.0


class ApproachParams(BaseModel):
    """How the grippers reach a grasp point: from above, then straight down."""

    version: int = 1
    clearance_m: float = Field(0.10, gt=0, description="Hover height above a grasp point")
    travel_speed_m_s: float = Field(0.30, gt=0, description="Peak speed of free moves")
    descend_speed_m_s: float = Field(0.10, gt=0, description="Peak speed of the last descent")
    grasp_depth_m: float = Field(
        0.0, ge=0, description="How far below the table-surface point the fingers close"
    )
    contact_force_n: float = Field(
        2.0,
        gt=0,
        description="A descent along the camera's ray stops once a wrist force, zeroed before the "
        "approach, reaches this (the fingertips on the cloth or the table)",
    )


@dataclass(frozen=True)
class QuinticSamples:
    """A quintic segment sampled at a fixed step: t (N,), position/velocity/acceleration (N, D)."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def _samples_for(duration: float, dt: float) -> int:
    """Number of cycles covering ``duration``; the segment is stretched to a whole number."""
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if not (duration >= 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a non-negative number of seconds, got {duration!r}")
    return max(1, math.ceil(duration / dt - 1e-9))


def quintic_segment(
    p0,
    p1,
    duration: float,
    dt: float,
    v0=None,
    v1=None,
    a0=None,
    a1=None,
) -> QuinticSamples:
    """Fifth-order polynomial from p0 to p1 with velocity and acceleration at both ends.

    The flinging motion of the paper (Sec. V-A-1) "based on fifth-order polynomial
    interpolation": six boundary conditions (position, velocity, acceleration at t = 0 and
    t = T) fix the six coefficients. Omitted velocities and accelerations are zero
    (rest to rest). The duration is rounded up to a whole number of cycles ``dt`` so that
    every sample falls on the controller cycle, and the last sample is exactly ``p1``.
    """
    p0 = np.atleast_1d(np.asarray(p0, dtype=float))
    p1 = np.atleast_1d(np.asarray(p1, dtype=float))
    if p0.shape != p1.shape or p0.ndim != 1:
        raise ValueError(
            f"p0 and p1 must be vectors of the same length, got {p0.shape} and {p1.shape}"
        )
    zero = np.zeros_like(p0)
    v0, v1, a0, a1 = (
        zero if x is None else np.broadcast_to(np.asarray(x, float), p0.shape)
        for x in (v0, v1, a0, a1)
    )
    n = _samples_for(duration, dt)
    T = n * dt
    h = p1 - p0
    c0, c1, c2 = p0, v0, a0 / 2.0
    c3 = (20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T**2) / (2 * T**3)
    c4 = (-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T**2) / (2 * T**4)
    c5 = (12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T**2) / (2 * T**5)
    t = np.arange(n + 1) * dt
    tt = t[:, None]
    position = c0 + tt * (c1 + tt * (c2 + tt * (c3 + tt * (c4 + tt * c5))))
    velocity = c1 + tt * (2 * c2 + tt * (3 * c3 + tt * (4 * c4 + tt * 5 * c5)))
    acceleration = 2 * c2 + tt * (6 * c3 + tt * (12 * c4 + tt * 20 * c5))
    # Floating-point evaluation at t = T is off by an ulp or so; the target is exact.
    position[-1] = p1
    return QuinticSamples(t=t, position=position, velocity=velocity, acceleration=acceleration)


def rest_to_rest_duration(distance: float, peak_speed: float) -> float:
    """Duration of a rest-to-rest quintic over ``distance`` whose peak speed is ``peak_speed``."""
    if peak_speed <= 0:
        raise ValueError(f"peak speed must be positive, got {peak_speed!r}")
    return _QUINTIC_PEAK_SPEED_FACTOR * float(distance) / peak_speed


def _as_point(value, name: str) -> np.ndarray:
    point = np.asarray(value, dtype=float)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be a finite 3-vector in metres, got {value!r}")
    return point


@dataclass(frozen=True)
class DualArmTrajectory:
    """Both tool points sampled at the controller cycle: left and right (N, 3) in metres."""

    dt: float
    left: np.ndarray
    right: np.ndarray

    def __post_init__(self) -> None:
        left = np.asarray(self.left, dtype=float)
        right = np.asarray(self.right, dtype=float)
        if left.ndim != 2 or left.shape[1] != 3 or left.shape != right.shape or len(left) == 0:
            raise ValueError(
                f"left and right must both be (N, 3) with N >= 1, got {left.shape} and {right.shape}"
            )
        if not (self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt!r}")
        object.__setattr__(self, "left", left)
        object.__setattr__(self, "right", right)

    @classmethod
    def hold(cls, left, right, dt: float, samples: int = 1) -> DualArmTrajectory:
        """Both arms standing still for ``samples`` cycles."""
        left, right = _as_point(left, "left"), _as_point(right, "right")
        return cls(dt=dt, left=np.tile(left, (samples, 1)), right=np.tile(right, (samples, 1)))

    @classmethod
    def one_arm(
        cls, arm: Literal["left", "right"], path: np.ndarray, idle_position, dt: float
    ) -> DualArmTrajectory:
        """A single-arm path (N, 3) with the other arm held at ``idle_position``."""
        path = np.asarray(path, dtype=float)
        idle = np.tile(_as_point(idle_position, "idle_position"), (len(path), 1))
        if arm == "left":
            return cls(dt=dt, left=path, right=idle)
        if arm == "right":
            return cls(dt=dt, left=idle, right=path)
        raise ValueError(f"arm must be 'left' or 'right', got {arm!r}")

    def __len__(self) -> int:
        return len(self.left)

    @property
    def duration(self) -> float:
        return (len(self.left) - 1) * self.dt

    @property
    def end(self) -> tuple[np.ndarray, np.ndarray]:
        return self.left[-1], self.right[-1]

    def concat(self, other: DualArmTrajectory) -> DualArmTrajectory:
        """This trajectory followed by ``other``, which must start where this one ends.

        The shared sample is kept once, so the joined trajectory stays on the cycle.
        """
        if not math.isclose(self.dt, other.dt, rel_tol=1e-9):
            raise ValueError(f"cannot join trajectories with cycles {self.dt} and {other.dt}")
        gap = max(
            float(np.linalg.norm(self.left[-1] - other.left[0])),
            float(np.linalg.norm(self.right[-1] - other.right[0])),
        )
        if gap > 1e-6:
            raise ValueError(f"trajectories do not join: a {gap * 1000:.1f} mm jump")
        return DualArmTrajectory(
            dt=self.dt,
            left=np.concatenate([self.left, other.left[1:]]),
            right=np.concatenate([self.right, other.right[1:]]),
        )

    def velocities(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-cycle velocities (N-1, 3) of the left and right tool points, in m/s."""
        return np.diff(self.left, axis=0) / self.dt, np.diff(self.right, axis=0) / self.dt

    def accelerations(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-cycle accelerations (N-2, 3) of the left and right tool points, in m/s²."""
        dt2 = self.dt * self.dt
        return np.diff(self.left, n=2, axis=0) / dt2, np.diff(self.right, n=2, axis=0) / dt2


def plan_move(
    left_start, right_start, left_goal, right_goal, peak_speed: float, dt: float
) -> DualArmTrajectory:
    """Both arms rest to rest in straight lines, synchronised: the longer move sets the time."""
    ls, rs = _as_point(left_start, "left_start"), _as_point(right_start, "right_start")
    lg, rg = _as_point(left_goal, "left_goal"), _as_point(right_goal, "right_goal")
    distance = max(float(np.linalg.norm(lg - ls)), float(np.linalg.norm(rg - rs)))
    duration = rest_to_rest_duration(distance, peak_speed)
    left = quintic_segment(ls, lg, duration, dt).position
    right = quintic_segment(rs, rg, duration, dt).position
    return DualArmTrajectory(dt=dt, left=left, right=right)


def plan_lift(
    left_start, right_start, height: float, params: PrimitiveParams, dt: float
) -> DualArmTrajectory:
    """Lift both grippers straight up to ``height`` above the table (Grasp&Fling, Sec. V-A-1).

    The peak speed is the lift speed of ``params.randomize`` (the cell's one lift speed).
    """
    ls, rs = _as_point(left_start, "left_start"), _as_point(right_start, "right_start")
    lg, rg = ls.copy(), rs.copy()
    lg[2] = rg[2] = height
    return plan_move(ls, rs, lg, rg, params.randomize.lift_speed_m_s, dt)


def plan_approach(
    left_start, right_start, left_target, right_target, params: ApproachParams, dt: float
) -> DualArmTrajectory:
    """From wherever the grippers are to above the grasp points, then straight down onto them."""
    ls, rs = _as_point(left_start, "left_start"), _as_point(right_start, "right_start")
    lt, rt = _as_point(left_target, "left_target"), _as_point(right_target, "right_target")
    up = np.array([0.0, 0.0, params.clearance_m])
    depth = np.array([0.0, 0.0, params.grasp_depth_m])
    travel = plan_move(ls, rs, lt + up, rt + up, params.travel_speed_m_s, dt)
    descend = plan_move(lt + up, rt + up, lt - depth, rt - depth, params.descend_speed_m_s, dt)
    return travel.concat(descend)


def point_on_ray(camera, through, z: float) -> np.ndarray:
    """The point at height ``z`` on the line from the camera's centre through ``through``."""
    c, p = _as_point(camera, "camera"), _as_point(through, "through")
    if c[2] - p[2] < 1e-6:
        raise ValueError(
            f"the camera at height {c[2]:.3f} m must be above the point it sees, at {p[2]:.3f} m"
        )
    return p + (c - p) * (float(z) - p[2]) / (c[2] - p[2])


def plan_ray_approach(
    left_start,
    right_start,
    camera,
    left_target,
    right_target,
    params: ApproachParams,
    dt: float,
) -> tuple[DualArmTrajectory, DualArmTrajectory]:
    """The approach along the camera's rays: the travel to the hover points, and the descent.

    A grasp point seen at a pixel lies somewhere on the camera's ray through that pixel;
    its table-surface point ``left_target``/``right_target`` (the homography's) is where that
    ray meets the table. Each gripper travels to the ray's point ``clearance_m`` above the
    table point, then descends along the ray to its point ``grasp_depth_m`` below it; the
    cell runs the descent as a guarded move that stops on contact, so that the fingers meet
    the cloth the camera saw at whatever height it lies (``plan_approach`` descends
    vertically onto the table point instead).
    """
    ls, rs = _as_point(left_start, "left_start"), _as_point(right_start, "right_start")
    cam = _as_point(camera, "camera")
    hovers, ends = [], []
    for name, target in (("left_target", left_target), ("right_target", right_target)):
        t = _as_point(target, name)
        if cam[2] - t[2] <= params.clearance_m:
            raise ValueError(
                f"the camera at height {cam[2]:.3f} m is not above the hover point "
                f"{params.clearance_m:.3f} m over {name}"
            )
        hovers.append(point_on_ray(cam, t, t[2] + params.clearance_m))
        ends.append(point_on_ray(cam, t, t[2] - params.grasp_depth_m))
    travel = plan_move(ls, rs, hovers[0], hovers[1], params.travel_speed_m_s, dt)
    descent = plan_move(hovers[0], hovers[1], ends[0], ends[1], params.descend_speed_m_s, dt)
    return travel, descent


def plan_fling(
    left_start, right_start, params: FlingParams, dt: float, forward=FORWARD
) -> DualArmTrajectory:
    """The fling from the stretched pose (paper, Sec. V-A-1, after FlingBot).

    A quintic forward stroke of ``fling_duration_s`` that raises both grippers to
    ``fling_height_m`` while moving them ``fling_forward_m`` forward, then a quintic
    lay-down of ``lay_down_duration_s`` that pulls them ``lay_down_backward_m`` back and
    down to ``lay_down_height_m``, where the garment is released. The gripper separation
    is kept as stretched. Both strokes are rest to rest, sampled at the cycle ``dt``.
    """
    ls, rs = _as_point(left_start, "left_start"), _as_point(right_start, "right_start")
    fwd = np.asarray(forward, dtype=float)
    fwd = fwd / np.linalg.norm(fwd)

    def waypoint(start: np.ndarray, along: float, height: float) -> np.ndarray:
        point = start + along * fwd
        point[2] = height
        return point

    top_l = waypoint(ls, params.fling_forward_m, params.fling_height_m)
    top_r = waypoint(rs, params.fling_forward_m, params.fling_height_m)
    back = params.fling_forward_m - params.lay_down_backward_m
    down_l = waypoint(ls, back, params.lay_down_height_m)
    down_r = waypoint(rs, back, params.lay_down_height_m)
    stroke = DualArmTrajectory(
        dt=dt,
        left=quintic_segment(ls, top_l, params.fling_duration_s, dt).position,
        right=quintic_segment(rs, top_r, params.fling_duration_s, dt).position,
    )
    lay_down = DualArmTrajectory(
        dt=dt,
        left=quintic_segment(top_l, down_l, params.lay_down_duration_s, dt).position,
        right=quintic_segment(top_r, down_r, params.lay_down_duration_s, dt).position,
    )
    return stroke.concat(lay_down)


@dataclass(frozen=True)
class RandomizePlan:
    """Randomize for one arm (paper, Sec. V-A-2): ``approach`` ends on the grasp point,
    the gripper closes, ``lift`` ends at the release point, the gripper opens.
    Both are (N, 3) tool positions sampled at ``dt``."""

    approach: np.ndarray
    lift: np.ndarray
    dt: float


def plan_randomize(
    start,
    grasp_point,
    params: RandomizeParams,
    dt: float,
    approach: ApproachParams | None = None,
    release_xy=None,
) -> RandomizePlan:
    """Grasp a garment point and carry it to the release point ``lift_height_m`` up.

    The paper releases "from a fixed position 0.78 m above the desk": ``release_xy`` is
    that fixed position; without it the garment is released straight above its grasp point.
    """
    approach = approach or ApproachParams()
    s, g = _as_point(start, "start"), _as_point(grasp_point, "grasp_point")
    reach = plan_approach(s, s, g, g, approach, dt).left
    release = (
        g.copy() if release_xy is None else np.array([*np.asarray(release_xy, float)[:2], 0.0])
    )
    release[2] = params.lift_height_m
    grasped = reach[-1]
    lift = plan_move(grasped, grasped, release, release, params.lift_speed_m_s, dt).left
    return RandomizePlan(approach=reach, lift=lift, dt=dt)


StretchReason = Literal["force", "width", "timeout"]


@dataclass(frozen=True)
class StretchDecision:
    """One cycle of the stretch: where to send the grippers next, and whether to stop.

    ``reason`` says why the stretch ended ("force": the pulling force reached
    ``stretch_force_n``; "width": the separation reached ``max_width_m``; "timeout": the
    time cap), or None while it goes on.
    """

    left: np.ndarray
    right: np.ndarray
    done: bool
    reason: StretchReason | None
    width: float


def stretch_step(
    left,
    right,
    force_left: float,
    force_right: float,
    params: FlingParams,
    dt: float,
    elapsed_s: float = 0.0,
) -> StretchDecision:
    """One control cycle of the stretch (paper, Sec. V-A-1): pull apart until 0.8 N.

    ``force_left``/``force_right`` are the magnitudes in newtons of the wrist forces,
    biased with the garment hanging, so they measure the pull of the fabric. Each gripper
    moves outward along the line between the grippers at ``stretch_speed_m_s``; the stretch
    stops when the larger of the two forces reaches ``stretch_force_n`` (the larger, so that
    one snagged side cannot tear the garment), when the width would exceed ``max_width_m``
    (the last step is clipped to it), or once ``elapsed_s`` reaches ``stretch_timeout_s``.
    """
    lp, rp = _as_point(left, "left"), _as_point(right, "right")
    for name, value in (("force_left", force_left), ("force_right", force_right)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be a finite force in newtons, got {value!r}")
    axis = rp - lp
    axis[2] = 0.0  # the stretch stays horizontal even if the grippers differ in height
    width = float(np.linalg.norm(axis))
    if width < 1e-9:
        raise ValueError("the grippers are at the same point: no stretch direction")
    axis /= width
    if max(force_left, force_right) >= params.stretch_force_n:
        return StretchDecision(lp, rp, True, "force", width)
    if width >= params.max_width_m - 1e-12:
        return StretchDecision(lp, rp, True, "width", width)
    if elapsed_s >= params.stretch_timeout_s:
        return StretchDecision(lp, rp, True, "timeout", width)
    step = min(params.stretch_speed_m_s * dt, (params.max_width_m - width) / 2.0)
    new_width = width + 2.0 * step
    reached_cap = new_width >= params.max_width_m - 1e-12
    return StretchDecision(
        lp - step * axis,
        rp + step * axis,
        reached_cap,
        "width" if reached_cap else None,
        new_width,
    )
