"""Grasps approached along the camera's ray: a fold seen through a tilted camera is met.

The scene: a camera above and in front of the table, a fold of cloth of known height at a
known place, and flat cloth (at table height) elsewhere. The pixel that sees the top of the
fold maps, through the table plane's homography, to a table point beside it; a gripper that
comes down vertically there closes beyond its capture radius of the fold. The cell with the
camera's pose in its calibration comes down along the ray instead and stops on the contact.
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_client.calibration import CameraPose, fit_homography
from robot_client.cell import Cell
from robot_client.devices import Wrench
from robot_client.executor import ThreadedExecutor
from robot_client.motion import ApproachParams, plan_ray_approach, point_on_ray
from tests.robot_client.test_safety import FakeCamera, RecordingArm

CAMERA = np.array([0.6, -0.5, 1.3])  # tilted: far in front of the grasp points
CAPTURE_RADIUS_M = 0.03  # the simulated gripper's (SimWorldConfig.grasp_radius_m)
FOLD = np.array([0.45, 0.40, 0.046])  # the top of the fold the left pixel sees
FLAT = np.array([0.75, 0.42, 0.0])  # flat cloth at table height the right pixel sees
CONTACT_N = 5.0

# Pixels are millimetres on the table: 1000 px per metre, no offset.
HOMOGRAPHY = fit_homography(
    [[0, 0], [1000, 0], [1000, 1000], [0, 1000]], [[0, 0], [1, 0], [1, 1], [0, 1]]
)


def with_pose(calibration, position):
    rotation = np.diag([1.0, -1.0, -1.0])  # looking down; only the position matters here
    t = -rotation @ np.asarray(position, float)
    pose = CameraPose(
        rotation=rotation.tolist(),
        translation_m=tuple(t.tolist()),
        position_m=tuple(np.asarray(position, float).tolist()),
        rms_reprojection_px=0.0,
    )
    return calibration.model_copy(update={"camera_pose": pose})


def pixel_seeing(point) -> tuple[float, float]:
    """The pixel whose ray from the camera passes through ``point``."""
    table = point_on_ray(CAMERA, point, 0.0)
    return float(table[0] * 1000), float(table[1] * 1000)


class Cloth:
    """Two pieces of cloth on the table: the fold (a plateau of radius 40 mm at its
    height) and a flat piece at table height around ``FLAT``."""

    pieces = ((FOLD, 0.04), (FLAT, 0.1))

    def height(self, xy) -> float | None:
        tops = [p[2] for p, r in self.pieces if np.linalg.norm(np.subtract(xy, p[:2])) <= r]
        return max(tops) if tops else None


class ContactSensor:
    """A wrist sensor that reads ``CONTACT_N`` while the tool is as low as the cloth (or
    the table) under it."""

    def __init__(self, name: str, arm: RecordingArm, cloth: Cloth) -> None:
        self.name, self.arm, self.cloth = name, arm, cloth
        self.offset = 0.0
        self.is_connected = False
        self.reads = 0

    def raw(self) -> float:
        p = self.arm.tool_position()
        surface = self.cloth.height(p[:2])
        return CONTACT_N if p[2] <= (0.0 if surface is None else surface) else 0.0

    def connect(self) -> None:
        self.is_connected = True

    def close(self) -> None:
        self.is_connected = False

    def bias(self) -> None:
        self.offset = self.raw()

    def read(self) -> Wrench:
        self.reads += 1
        return Wrench(0.0, 0.0, self.raw() - self.offset, 0.0, 0.0, 0.0)


class CapturingGripper:
    """Holds cloth when it closes within the capture radius of a piece's top, no higher
    than 20 mm above it (as ``SimWorld.grasp`` would)."""

    def __init__(self, name: str, arm: RecordingArm, cloth: Cloth) -> None:
        self.name, self.arm, self.cloth = name, arm, cloth
        self.holding = False
        self.closed_at: np.ndarray | None = None
        self.is_connected = False

    def connect(self) -> None:
        self.is_connected = True

    def close(self) -> None:
        self.is_connected = False

    def release(self) -> None:
        self.holding = False

    def grip(self) -> bool:
        p = self.arm.tool_position()
        self.closed_at = p
        self.holding = any(
            np.linalg.norm(p[:2] - top[:2]) <= CAPTURE_RADIUS_M and p[2] - top[2] <= 0.02
            for top, _ in self.cloth.pieces
        )
        return self.holding

    def is_holding(self) -> bool:
        return self.holding


def make_cell(calibration) -> tuple[Cell, dict]:
    cloth = Cloth()
    left = RecordingArm("left", (0.3, 0.0, 0.3))
    right = RecordingArm("right", (0.9, 0.0, 0.3))
    parts = {
        "left_gripper": CapturingGripper("hand-left", left, cloth),
        "right_gripper": CapturingGripper("hand-right", right, cloth),
        "left_ft": ContactSensor("ft-left", left, cloth),
        "right_ft": ContactSensor("ft-right", right, cloth),
    }
    cell = Cell(
        left_arm=left,
        right_arm=right,
        camera=FakeCamera(),
        calibration=calibration,
        executor=ThreadedExecutor(left, right),
        **parts,
    )
    return cell, parts


def approach_and_grip(cell: Cell, parts: dict) -> tuple[np.ndarray, np.ndarray]:
    """Run the cell's approach to the two pixels as ``grasp_and_fling`` does, and grip."""
    left_t, right_t = cell.table_points(pixel_seeing(FOLD), pixel_seeing(FLAT))
    camera = cell.camera_centre()
    if camera is None:
        cell._approach(left_t, right_t)
    else:
        cell._approach_along_rays(camera, left_t, right_t)
    for side in ("left", "right"):
        parts[f"{side}_gripper"].grip()
    return parts["left_gripper"].closed_at, parts["right_gripper"].closed_at


def test_the_ray_through_a_point_meets_the_table_beyond_the_capture_radius():
    table = point_on_ray(CAMERA, FOLD, 0.0)
    assert table[2] == pytest.approx(0.0)
    # the fold seen through the tilted camera maps 30+ mm away from it on the table
    offset = np.linalg.norm(table[:2] - FOLD[:2])
    assert offset > CAPTURE_RADIUS_M
    back = point_on_ray(CAMERA, table, FOLD[2])
    np.testing.assert_allclose(back, FOLD, atol=1e-12)
    with pytest.raises(ValueError, match="must be above the point"):
        point_on_ray(FOLD, CAMERA, 0.0)


def test_the_ray_approach_hovers_and_ends_on_the_rays():
    params = ApproachParams()
    left_t, right_t = point_on_ray(CAMERA, FOLD, 0.0), FLAT
    travel, descent = plan_ray_approach(
        (0.3, 0.0, 0.3), (0.9, 0.0, 0.3), CAMERA, left_t, right_t, params, 0.008
    )
    np.testing.assert_allclose(travel.end[0], descent.left[0])
    assert descent.left[0][2] == pytest.approx(params.clearance_m)
    np.testing.assert_allclose(descent.end[0], left_t, atol=1e-12)
    np.testing.assert_allclose(descent.end[1], right_t, atol=1e-12)
    # every sample of the descent lies on the ray: the fold's point is on the path
    direction = (CAMERA - left_t) / np.linalg.norm(CAMERA - left_t)
    rel = descent.left - left_t
    np.testing.assert_allclose(np.cross(rel, direction), 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="not above the hover point"):
        plan_ray_approach(
            (0.3, 0.0, 0.3), (0.9, 0.0, 0.3), (0.6, -0.5, 0.05), left_t, right_t, params, 0.008
        )


def test_a_vertical_approach_through_a_tilted_camera_misses_the_fold():
    cell, parts = make_cell(HOMOGRAPHY.model_copy(update={"version": 1}))
    assert cell.camera_centre() is None
    left_at, _ = approach_and_grip(cell, parts)
    np.testing.assert_allclose(left_at, point_on_ray(CAMERA, FOLD, 0.0), atol=1e-9)
    assert not parts["left_gripper"].holding
    assert parts["right_gripper"].holding
    # the descent was straight down onto the table point
    path = cell.left_arm.path()
    np.testing.assert_allclose(path[-50:, :2], np.tile(left_at[:2], (50, 1)), atol=1e-9)
    outcome = cell.grasp_and_fling(pixel_seeing(FOLD), pixel_seeing(FLAT))
    assert outcome.outcome == "grasp_failure"
    assert "hand-left closed on nothing" in outcome.detail


def test_the_ray_approach_stops_on_the_fold_and_grasps_it():
    cell, parts = make_cell(with_pose(HOMOGRAPHY, CAMERA))
    left_at, right_at = approach_and_grip(cell, parts)
    # the left arm touched the fold's top (within one cycle's descent) on its ray ...
    assert left_at[2] == pytest.approx(FOLD[2], abs=0.001)
    np.testing.assert_allclose(left_at[:2], FOLD[:2], atol=0.001)
    assert parts["left_gripper"].holding
    # ... and the right arm went on alone, down to the flat cloth at table height: the
    # point it closes at is the one the vertical approach closes at
    np.testing.assert_allclose(right_at, FLAT, atol=0.001)
    assert parts["right_gripper"].holding


def test_on_flat_cloth_the_ray_and_the_vertical_approach_close_at_one_point():
    ray_cell, ray_parts = make_cell(with_pose(HOMOGRAPHY, CAMERA))
    vertical_cell, vertical_parts = make_cell(HOMOGRAPHY)
    _, ray_right = approach_and_grip(ray_cell, ray_parts)
    _, vertical_right = approach_and_grip(vertical_cell, vertical_parts)
    assert np.linalg.norm(ray_right - vertical_right) < 0.001


def test_grasp_and_fling_at_pixels_takes_the_ray_with_a_pose():
    cell, parts = make_cell(with_pose(HOMOGRAPHY, CAMERA))
    outcome = cell.grasp_and_fling(pixel_seeing(FOLD), pixel_seeing(FLAT))
    # the fake sensors read no pull, so the stretch runs to its cap; the grasp held
    assert outcome.outcome != "grasp_failure", outcome.detail
    np.testing.assert_allclose(parts["left_gripper"].closed_at[:2], FOLD[:2], atol=0.001)
    # the outcome records the pixels' table points, as with the vertical approach
    np.testing.assert_allclose(outcome.left_table, point_on_ray(CAMERA, FOLD, 0.0), atol=1e-9)


def test_a_force_over_the_abort_threshold_stops_a_descent_as_a_failure():
    cell, parts = make_cell(with_pose(HOMOGRAPHY, CAMERA))
    right = cell.right_arm
    # an arm pushing into something once it is under the hover height
    parts["right_ft"].raw = lambda: 50.0 if right.tool_position()[2] < 0.09 else 0.0
    outcome = cell.grasp_and_fling(pixel_seeing(FOLD), pixel_seeing(FLAT))
    assert outcome.outcome == "motion_failure"
    assert "approach: ft-right wrist force 50.0 N is over the abort threshold" in outcome.detail
    assert 0.08 < right.path()[:, 2].min() < 0.09  # stopped within a cycle of it
