"""Safety: an unsafe plan never reaches an arm, and the cell's primitives report failures.

The arms here record every position they are sent; the wrist sensors read a force that
grows once the grippers are farther apart than the garment is wide, like a hanging shirt.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from robot_client.calibration import fit_homography
from robot_client.cell import Cell
from robot_client.devices import Wrench
from robot_client.executor import MotionError, ThreadedExecutor
from robot_client.motion import DualArmTrajectory, plan_fling, plan_move
from robot_client.params import FlingParams
from robot_client.safety import (
    ForceAbort,
    SafetyLimits,
    UnsafePlan,
    WorkspaceBox,
    check_force,
    check_plan,
    workspace_shift,
)

CYCLE = 0.008
LIMITS = SafetyLimits()


class RecordingArm:
    def __init__(self, name: str, position, fail_after: int | None = None) -> None:
        self.name = name
        self.cycle_s = CYCLE
        self.position = np.asarray(position, dtype=float)
        self.received: list[np.ndarray] = []
        self.halted = 0
        self.fail_after = fail_after
        self.lock = threading.Lock()
        self.is_connected = False

    def connect(self) -> None:
        self.is_connected = True

    def close(self) -> None:
        self.is_connected = False

    def tool_position(self) -> np.ndarray:
        return self.position.copy()

    def stream(self, positions: np.ndarray, guard=None) -> None:
        for p in positions:
            if guard is not None:
                try:
                    guard()
                except BaseException:
                    self.halt()
                    raise
            if self.fail_after is not None and len(self.received) >= self.fail_after:
                raise ConnectionResetError("controller dropped the connection")
            with self.lock:
                self.received.append(np.array(p))
                self.position = np.array(p)

    def halt(self) -> None:
        self.halted += 1

    def path(self) -> np.ndarray:
        return np.array(self.received).reshape(-1, 3)


class FakeGripper:
    def __init__(self, name: str, grips: bool = True, lets_go: bool = True) -> None:
        self.name = name
        self.grips = grips
        self.lets_go = lets_go
        self.holding = False
        self.is_connected = False

    def connect(self) -> None:
        self.is_connected = True

    def close(self) -> None:
        self.is_connected = False

    def release(self) -> None:
        if self.lets_go:
            self.holding = False

    def grip(self) -> bool:
        self.holding = self.grips
        return self.holding

    def is_holding(self) -> bool:
        return self.holding


class FakeShirtSensor:
    """A wrist force of 25 N per metre of stretch beyond the garment's width."""

    def __init__(self, name: str, arms, garment_width_m: float = 0.5, extra_n: float = 0.0) -> None:
        self.name = name
        self.arms = arms
        self.garment_width_m = garment_width_m
        self.extra_n = extra_n
        self.offset = 0.0
        self.biased = 0
        self.is_connected = False

    def raw(self) -> float:
        left, right = (arm.tool_position() for arm in self.arms)
        width = float(np.linalg.norm((right - left)[:2]))
        return 2.0 + max(0.0, width - self.garment_width_m) * 25.0 + self.extra_n

    def connect(self) -> None:
        self.is_connected = True

    def close(self) -> None:
        self.is_connected = False

    def bias(self) -> None:
        self.biased += 1
        self.offset = self.raw()

    def read(self) -> Wrench:
        return Wrench(0.0, 0.0, self.raw() - self.offset, 0.0, 0.0, 0.0)


class FakeCamera:
    name = "camera"
    is_connected = False

    def connect(self) -> None:
        self.is_connected = True

    def close(self) -> None:
        self.is_connected = False

    def capture(self) -> np.ndarray:
        return np.zeros((8, 8, 3), np.uint8)


# Pixels are millimetres on the table: 1000 px per metre, no offset.
CALIBRATION = fit_homography(
    [[0, 0], [1000, 0], [1000, 1000], [0, 1000]], [[0, 0], [1, 0], [1, 1], [0, 1]]
)


def make_cell(fail_after=None, grips=(True, True), lets_go=(True, True), extra_n=0.0, **kwargs):
    left = RecordingArm("left", (0.3, 0.0, 0.3), fail_after=fail_after)
    right = RecordingArm("right", (0.9, 0.0, 0.3))
    ft_left = FakeShirtSensor("ft-left", (left, right), extra_n=extra_n)
    ft_right = FakeShirtSensor("ft-right", (left, right))
    cell = Cell(
        left_arm=left,
        right_arm=right,
        left_gripper=FakeGripper("hand-left", grips[0], lets_go[0]),
        right_gripper=FakeGripper("hand-right", grips[1], lets_go[1]),
        left_ft=ft_left,
        right_ft=ft_right,
        camera=FakeCamera(),
        calibration=CALIBRATION,
        executor=ThreadedExecutor(left, right),
        **kwargs,
    )
    return cell, left, right


def straight(
    left_goal, right_goal, left_start=(0.3, 0.0, 0.3), right_start=(0.9, 0.0, 0.3), speed=0.3
):
    return plan_move(left_start, right_start, left_goal, right_goal, speed, CYCLE)


# --- check_plan ------------------------------------------------------------------------


def test_a_normal_fling_passes():
    check_plan(plan_fling([0.3, 0.3, 0.55], [0.9, 0.3, 0.55], FlingParams(), CYCLE), LIMITS)


@pytest.mark.parametrize(
    ("traj", "message"),
    [
        (
            straight((0.3, 0.0, 1.5), (0.9, 0.0, 0.3)),
            r"left arm leaves its workspace at t=.* is outside",
        ),
        (straight((0.3, 0.0, 0.3), (1.5, 0.0, 0.3)), "right arm leaves its workspace"),
        (
            straight((0.6, 0.0, 0.3), (0.62, 0.0, 0.3)),
            r"arms come \d+ mm apart at t=.* \(minimum 80 mm\)",
        ),
        (
            straight((0.3, 0.9, 0.3), (0.9, 0.0, 0.3), speed=3.0),
            r"left arm would move at .* m/s .*limit 2.0",
        ),
        (
            DualArmTrajectory(
                dt=CYCLE,
                left=np.array([[0.3, 0, 0.3], [0.3, 0, 0.3], [0.3, 0.01, 0.3]]),
                right=np.array([[0.9, 0, 0.3]] * 3),
            ),
            r"left arm would accelerate at 156\.2 m/s²",
        ),
        (
            DualArmTrajectory(
                dt=CYCLE, left=np.array([[0.3, np.nan, 0.3]]), right=np.array([[0.9, 0, 0.3]])
            ),
            "non-finite",
        ),
    ],
)
def test_check_plan_refuses_with_a_reason(traj, message):
    with pytest.raises(UnsafePlan, match=message):
        check_plan(traj, LIMITS)


def test_workspace_box_must_be_ordered():
    with pytest.raises(ValueError, match="below max"):
        WorkspaceBox(min=(0, 0, 1), max=(1, 1, 0))


def test_check_force_aborts_over_the_threshold_only():
    check_force("ft", Wrench(0, 0, 29.9, 0, 0, 0), LIMITS)
    with pytest.raises(ForceAbort, match=r"31\.0 N is over the abort threshold 30\.0 N"):
        check_force("ft", Wrench(0, 0, 31.0, 0, 0, 0), LIMITS)
    with pytest.raises(ForceAbort):
        check_force("ft", Wrench(math.nan, 0, 0, 0, 0, 0), LIMITS)


# --- nothing unsafe reaches an arm -----------------------------------------------------


@pytest.mark.parametrize(
    "traj",
    [
        straight((0.3, 0.0, 1.5), (0.9, 0.0, 0.3)),  # out of the workspace
        straight((0.6, 0.0, 0.3), (0.62, 0.0, 0.3)),  # arms too close
        straight((0.3, 0.9, 0.3), (0.9, 0.0, 0.3), speed=3.0),  # too fast
        straight(
            (0.35, 0.0, 0.3), (0.9, 0.0, 0.3), left_start=(0.5, 0.0, 0.3)
        ),  # not where the arm is
    ],
    ids=["workspace", "separation", "speed", "start"],
)
def test_an_unsafe_plan_never_reaches_the_arms(traj):
    cell, left, right = make_cell()
    with pytest.raises(UnsafePlan):
        cell.move(traj)
    assert left.received == [] and right.received == []


def test_a_force_over_the_limit_stops_the_arms_before_they_move():
    cell, left, right = make_cell(extra_n=40.0)  # something pulls 40 N on the left wrist
    with pytest.raises(ForceAbort):
        cell.move(straight((0.3, 0.0, 0.4), (0.9, 0.0, 0.4)))
    assert left.received == [] and right.received == []
    assert left.halted and right.halted


def test_a_force_rising_while_moving_stops_the_arms_within_one_cycle():
    cell, left, right = make_cell()
    # moving apart; unbiased, the sensor reads 2 N of shirt weight plus 25 N/m beyond 0.5 m
    traj = straight((0.0, 0.0, 0.3), (1.15, 0.0, 0.3), speed=0.3)
    cell.limits = LIMITS.model_copy(update={"force_abort_n": 5.0})
    with pytest.raises(ForceAbort):
        cell.move(traj)
    width = np.linalg.norm(right.position - left.position)
    # the 5 N width is 0.5 + (5 - 2) / 25 = 0.62 m; each arm moves at most 0.3 m/s, and
    # each sent at most one point past it (the other arm's thread may have crossed it)
    one_cycle = 0.3 * CYCLE
    assert 0.62 <= width <= 0.62 + 2 * 2 * one_cycle + 1e-9
    assert len(left.received) < len(traj) - 1
    assert left.halted and right.halted


def test_a_device_error_halts_the_other_arm():
    cell, _, right = make_cell(fail_after=5)
    with pytest.raises(MotionError, match="left failed while streaming: controller dropped"):
        cell.move(straight((0.3, 0.0, 0.4), (0.9, 0.0, 0.4)))
    assert right.halted >= 1


def test_the_executor_refuses_a_plan_at_another_cycle():
    _, left, right = make_cell()
    traj = DualArmTrajectory(
        dt=0.004, left=np.array([[0.3, 0, 0.3]] * 2), right=np.array([[0.9, 0, 0.3]] * 2)
    )
    with pytest.raises(UnsafePlan, match=r"streams at 8\.0 ms"):
        ThreadedExecutor(left, right).execute(traj)
    assert left.received == []


# --- the primitives --------------------------------------------------------------------


def test_grasp_and_fling_stretches_to_0_8_newton_and_flings_on_the_cycle():
    cell, left, _ = make_cell()
    outcome = cell.grasp_and_fling((450, 400), (750, 420))
    assert outcome.ok, outcome.detail
    assert outcome.stretch_reason == "force"
    # the shirt is 0.5 m wide; 0.8 N more at 25 N/m is 0.532 m
    assert outcome.stretch_width_m == pytest.approx(0.532, abs=0.002)
    np.testing.assert_allclose(outcome.left_table[:2], [0.45, 0.4], atol=1e-9)
    path = left.path()
    fling = FlingParams()
    assert path[:, 2].max() == pytest.approx(fling.fling_height_m)
    # every command is one cycle from the last: no jumps anywhere in the step
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= LIMITS.max_speed_m_s * CYCLE
    # and none is sent twice, except while holding still for the sensor bias: chunks
    # follow each other without a pause
    assert (steps == 0).sum() == math.ceil(cell.bias_hold_s / CYCLE)
    np.testing.assert_allclose(left.position, cell.home_left)
    assert not cell.left_gripper.is_holding()
    assert cell.left_ft.biased == 1


def test_grasp_pixels_are_given_to_the_arm_on_their_side():
    cell, _, _ = make_cell()
    outcome = cell.grasp_and_fling((750, 420), (450, 400))
    assert outcome.ok
    assert outcome.left_table[0] < outcome.right_table[0]


def test_an_out_of_reach_grasp_is_a_motion_failure_and_never_reaches_the_arm():
    cell, left, right = make_cell()
    outcome = cell.grasp_and_fling((450, 400), (1800, 400))
    assert outcome.outcome == "motion_failure"
    assert "right arm leaves its workspace" in outcome.detail
    for arm in (left, right):
        # the recovery may move the arms home, but only within their workspaces
        box = LIMITS.left_workspace if arm is left else LIMITS.right_workspace
        assert np.all(arm.path() >= np.array(box.min)) and np.all(arm.path() <= np.array(box.max))
    assert right.path()[:, 0].max() <= 0.9 + 1e-9


def test_an_empty_gripper_is_a_grasp_failure():
    cell, _, _ = make_cell(grips=(True, False))
    outcome = cell.grasp_and_fling((450, 400), (750, 420))
    assert outcome.outcome == "grasp_failure"
    assert "hand-right closed on nothing" in outcome.detail
    assert not cell.left_gripper.is_holding()


def test_a_gripper_that_does_not_let_go_is_a_release_failure():
    cell, _, _ = make_cell(lets_go=(True, False))
    outcome = cell.grasp_and_fling((450, 400), (750, 420))
    assert outcome.outcome == "release_failure"
    assert "hand-right still holds" in outcome.detail


def test_a_dropped_connection_is_a_motion_failure_not_an_exception():
    cell, _, _ = make_cell(fail_after=30)
    outcome = cell.grasp_and_fling((450, 400), (750, 420))
    assert outcome.outcome == "motion_failure"
    assert "controller dropped the connection" in outcome.detail


def test_the_stretch_stops_at_the_width_cap_on_a_loose_garment():
    cell, _, _ = make_cell()
    for ft in (cell.left_ft, cell.right_ft):
        ft.garment_width_m = 5.0
    outcome = cell.grasp_and_fling((450, 400), (750, 420))
    assert outcome.ok and outcome.stretch_reason == "width"
    assert outcome.stretch_width_m == pytest.approx(FlingParams().max_width_m)


def test_randomize_uses_the_nearer_arm_and_releases_at_0_78_m():
    cell, left, right = make_cell(randomize_release_xy=(0.7, 0.5))
    outcome = cell.randomize((800, 300))
    assert outcome.ok, outcome.detail
    assert np.ptp(left.path(), axis=0).max() == 0  # the other arm held still
    top = right.path()[np.argmax(right.path()[:, 2])]
    np.testing.assert_allclose(top, [0.7, 0.5, 0.78])
    assert not cell.right_gripper.is_holding()


def test_randomize_at_a_table_point_takes_this_drop_s_height_and_release_point():
    cell, _, right = make_cell(randomize_release_xy=(0.7, 0.5))
    outcome = cell.randomize_at((0.8, 0.4), release_xy=(0.65, 0.55), lift_height_m=0.7)
    assert outcome.ok, outcome.detail
    assert outcome.right_table == pytest.approx((0.8, 0.4, 0.0))
    top = right.path()[np.argmax(right.path()[:, 2])]
    np.testing.assert_allclose(top, [0.65, 0.55, 0.7])
    assert cell.randomize_at((0.8, np.nan)).outcome == "motion_failure"


def test_grasp_and_fling_at_table_points_gives_the_smaller_x_to_the_left_arm():
    cell, _, _ = make_cell()
    outcome = cell.grasp_and_fling_at((0.75, 0.42), (0.45, 0.40))
    assert outcome.ok, outcome.detail
    assert outcome.left_table == pytest.approx((0.45, 0.40, 0.0))
    assert outcome.right_table == pytest.approx((0.75, 0.42, 0.0))
    assert cell.grasp_and_fling_at((0.4, 0.4, 0.0, 1.0), (0.7, 0.4)).outcome == "motion_failure"


def test_randomize_grasping_nothing_is_a_grasp_failure():
    cell, _, _ = make_cell(grips=(False, False))
    assert cell.randomize((300, 300)).outcome == "grasp_failure"


def test_a_cell_that_can_settle_waits_for_the_garment_after_each_primitive():
    waits = []
    cell, _, _ = make_cell(settle=waits.append)
    assert cell.grasp_and_fling((450, 400), (750, 420)).ok
    assert cell.randomize((300, 300)).ok
    assert waits == [FlingParams().settle_timeout_s] * 2


def test_the_garment_is_carried_to_the_fling_start_before_the_stretch():
    cell, left, right = make_cell(fling_start_xy=(0.6, 0.25))
    assert cell.grasp_and_fling((450, 400), (750, 420)).ok
    top = int(np.argmax(left.path()[:, 2]))
    middle = (left.path()[top] + right.path()[top]) / 2
    fling = FlingParams()
    np.testing.assert_allclose(middle[:2], [0.6, 0.25 + fling.fling_forward_m], atol=1e-9)


# --- the fling stays inside the workspaces ---------------------------------------------


def inside(path: np.ndarray, box: WorkspaceBox, margin: float = 0.0) -> bool:
    lo, hi = np.array(box.min), np.array(box.max)
    lo[:2] += margin
    hi[:2] -= margin
    return bool(np.all(path >= lo - 1e-9) and np.all(path <= hi + 1e-9))


def test_a_fling_that_fits_is_not_shifted():
    plan = plan_fling([0.3, 0.3, 0.8], [0.9, 0.3, 0.8], FlingParams(), CYCLE)
    np.testing.assert_array_equal(workspace_shift(plan, LIMITS, 0.02), np.zeros(3))


@pytest.mark.parametrize(
    ("left", "right"),
    [
        ((0.3, 0.95, 0.8), (0.9, 0.95, 0.8)),  # grasped at the far edge: the stroke leaves
        ((0.40, 0.30, 0.8), (1.0, 0.95, 0.8)),  # stretched across the fling direction
        ((0.3, -0.10, 0.8), (0.9, -0.05, 0.8)),  # at the robot's edge: the lay-down leaves
        ((0.6, 0.9, 0.8), (1.18, 1.1, 0.8)),  # right arm in its far corner
    ],
    ids=["far-edge", "diagonal", "near-edge", "far-corner"],
)
def test_a_fling_from_near_the_workspace_edge_is_shifted_inside(left, right):
    fling = FlingParams()
    plain = plan_fling(left, right, fling, CYCLE)
    with pytest.raises(UnsafePlan, match="leaves its workspace"):
        check_plan(plain, LIMITS)
    shift = workspace_shift(plain, LIMITS, fling.workspace_margin_m)
    assert shift[2] == 0.0
    shifted = plan_fling(np.add(left, shift), np.add(right, shift), fling, CYCLE)
    check_plan(shifted, LIMITS)
    margin = fling.workspace_margin_m
    assert inside(shifted.left, LIMITS.left_workspace, margin)
    assert inside(shifted.right, LIMITS.right_workspace, margin)
    # the smallest shift: the path touches the margin on the side it was pushed from
    for axis in (0, 1):
        if shift[axis] == 0:
            continue
        edges = []
        for path, box in (
            (shifted.left, LIMITS.left_workspace),
            (shifted.right, LIMITS.right_workspace),
        ):
            if shift[axis] < 0:
                edges.append(box.max[axis] - margin - path[:, axis].max())
            else:
                edges.append(path[:, axis].min() - box.min[axis] - margin)
        assert min(edges) == pytest.approx(0.0, abs=1e-9)


def test_a_fling_inside_but_within_the_margin_of_an_edge_is_moved_off_it():
    # the left arm 10 mm from its side edge (-0.2 m): inside, but inside the 20 mm margin
    plan = plan_fling([-0.19, 0.3, 0.8], [0.5, 0.3, 0.8], FlingParams(), CYCLE)
    check_plan(plan, LIMITS)
    np.testing.assert_allclose(workspace_shift(plan, LIMITS, 0.02), [0.01, 0.0, 0.0], atol=1e-12)


def test_a_fling_with_less_room_than_the_margin_is_centred_in_the_room_there_is():
    # stretched along the fling direction, 0.78 m from back to front: with the stroke and
    # the lay-down the fling is 1.48 m deep, the workspaces 1.5 m; 10 mm is left each side
    left, right = (0.55, 0.73, 0.8), (0.6, -0.05, 0.8)
    plan = plan_fling(left, right, FlingParams(), CYCLE)
    shift = workspace_shift(plan, LIMITS, 0.02)
    shifted = plan_fling(np.add(left, shift), np.add(right, shift), FlingParams(), CYCLE)
    check_plan(shifted, LIMITS)
    low = min(shifted.left[:, 1].min(), shifted.right[:, 1].min()) - LIMITS.left_workspace.min[1]
    high = LIMITS.left_workspace.max[1] - max(shifted.left[:, 1].max(), shifted.right[:, 1].max())
    assert low == pytest.approx(0.01, abs=1e-6) and high == pytest.approx(0.01, abs=1e-6)


def test_a_fling_deeper_than_the_workspaces_cannot_be_shifted():
    limits = LIMITS.model_copy(
        update={
            "left_workspace": WorkspaceBox(min=(-0.2, 0.0, -0.01), max=(1.0, 0.6, 0.9)),
            "right_workspace": WorkspaceBox(min=(0.0, 0.0, -0.01), max=(1.2, 0.6, 0.9)),
        }
    )
    plan = plan_fling([0.3, 0.3, 0.8], [0.9, 0.3, 0.8], FlingParams(), CYCLE)  # 0.7 m deep
    with pytest.raises(
        UnsafePlan, match="cannot be shifted into the workspaces along y: it is 100 mm deeper"
    ):
        workspace_shift(plan, limits, 0.0)
    with pytest.raises(ValueError, match="workspace margin"):
        workspace_shift(plan, LIMITS, -0.01)


def test_a_grasp_near_the_far_edge_flings_inside_the_workspace():
    # grasped 1.0 m and 1.05 m out, no fling start: lifted there, the stroke would end
    # 0.35 m further, 0.2 m past the arms' 1.2 m reach
    cell, left, right = make_cell()
    outcome = cell.grasp_and_fling((450, 1000), (750, 1050))
    assert outcome.ok, outcome.detail
    assert outcome.fling_shift_m is not None and outcome.fling_shift_m[1] < 0
    assert inside(left.path(), LIMITS.left_workspace)
    assert inside(right.path(), LIMITS.right_workspace)
    top = int(np.argmax(right.path()[:, 2]))
    fling = FlingParams()
    assert right.path()[top, 2] == pytest.approx(fling.fling_height_m)
    assert right.path()[:, 1].max() == pytest.approx(1.2 - fling.workspace_margin_m, abs=1e-6)
    # every command is still one cycle from the last
    for arm in (left, right):
        steps = np.linalg.norm(np.diff(arm.path(), axis=0), axis=1)
        assert steps.max() <= LIMITS.max_speed_m_s * CYCLE


def test_a_fling_that_fits_runs_where_the_stretch_ended():
    cell, _, _ = make_cell()
    outcome = cell.grasp_and_fling((450, 400), (750, 420))
    assert outcome.ok and outcome.fling_shift_m is None


def test_the_executor_streams_both_arms_at_once():
    # each arm waits at every sample for the other: only simultaneous streams get through
    barrier = threading.Barrier(2, timeout=10)

    class LockstepArm(RecordingArm):
        def stream(self, positions, guard=None):
            for p in positions:
                barrier.wait()
                super().stream([p], guard)

    left, right = LockstepArm("left", (0.3, 0, 0.3)), LockstepArm("right", (0.9, 0, 0.3))
    traj = straight((0.3, 0.1, 0.3), (0.9, 0.1, 0.3))
    ThreadedExecutor(left, right).execute(traj)
    assert len(left.received) == len(right.received) == len(traj) - 1
    np.testing.assert_allclose(left.path(), traj.left[1:])
