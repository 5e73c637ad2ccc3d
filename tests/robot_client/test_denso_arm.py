"""The DENSO RC8 arm driver against the fake RC8 over loopback b-CAP."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError

from robot_client.calibration import fit_homography
from robot_client.cell import Cell
from robot_client.devices import Arm, Wrench
from robot_client.drivers.bcap import (
    E_BUF_FULL,
    E_CAO_OBJECT_NOTFOUND,
    S_BUF_FULL,
    BcapConnectionError,
    BcapError,
)
from robot_client.drivers.denso import ArmHaltedError, DensoArm, DensoArmConfig, read_joints
from robot_client.executor import ThreadedExecutor
from robot_client.fakes.rc8 import PROVIDER, FakeRC8
from robot_client.motion import plan_move
from robot_client.safety import ForceAbort

FIGURE = 5


@pytest.fixture
def rc8():
    with FakeRC8() as fake:
        yield fake


def _config(rc8: FakeRC8, **overrides) -> DensoArmConfig:
    fields = dict(
        name="left",
        host=rc8.host,
        port=rc8.port,
        timeout_s=1.0,
        max_tool_speed_m_s=3.0,
        base_origin_m=(0.6, -0.2, 0.0),
        base_yaw_deg=90.0,
        figure=FIGURE,
        ext_speed_percent=30.0,
    )
    fields.update(overrides)
    return DensoArmConfig(**fields)


@pytest.fixture
def arm(rc8):
    arm = DensoArm(_config(rc8))
    arm.connect()
    yield arm
    arm.close()


def _names(calls) -> list[str]:
    return [c.command or c.function for c in calls]


SESSION = ["ServiceStart", "Controller_Connect", "Controller_GetRobot"]


def test_connect_opens_the_halt_connection_then_takes_the_arm(arm, rc8):
    assert isinstance(arm, Arm) and arm.is_connected
    # the halt connection holds a robot handle only; the motion one takes the arm
    assert _names(rc8.calls) == [*SESSION, *SESSION, "TakeArm", "Motor", "ExtSpeed"]
    assert rc8.calls[1].args[1] == PROVIDER
    assert rc8.calls[2].args[1] == "Arm" and rc8.calls[5].args[1] == "Arm"
    assert rc8.calls[7].args[2] == [1, 0]
    assert rc8.arm_taken and rc8.motor_on
    assert rc8.ext_speed == [30.0, 20.0, 20.0]


def test_takearm_is_group_0_keep_0_so_a_leftover_tool_or_work_is_reset(rc8):
    # a pendant program left Tool 3, Work 2 and a 10 % internal speed set
    rc8.tool, rc8.work, rc8.internal_speed = 3, 2, 10.0
    arm = DensoArm(_config(rc8))
    arm.connect()
    try:
        (take,) = rc8.calls_to("Robot_Execute", "TakeArm")
        assert take.args[2] == [0, 0]
        assert (rc8.tool, rc8.work, rc8.internal_speed) == (0, 0, 100.0)
        assert not rc8.calls_to("Robot_Change")  # tool 0: the flange, nothing to select
    finally:
        arm.close()


def test_the_configured_tool_is_selected_right_after_takearm(rc8):
    arm = DensoArm(_config(rc8, tool=2))
    arm.connect()
    try:
        assert _names(rc8.calls)[6:] == ["TakeArm", "Robot_Change", "Motor", "ExtSpeed"]
        assert rc8.calls_to("Robot_Change")[0].args[1] == "Tool2"
        assert rc8.tool == 2
    finally:
        arm.close()
    with pytest.raises(ValidationError, match="tool"):
        _config(rc8, tool=64)


def test_close_gives_everything_back_in_order(rc8):
    arm = DensoArm(_config(rc8))
    arm.connect()
    arm.stream(np.array([[0.6, -0.1, 0.3]]))
    start = len(rc8.calls)
    arm.close()
    release = ["Robot_Release", "Controller_Disconnect", "ServiceStop"]
    assert _names(rc8.calls[start:]) == [
        "slvChangeMode",
        "Motor",
        "GiveArm",
        *release,
        *release,  # the halt connection
    ]
    assert rc8.calls[start].args[2] == 0
    assert rc8.calls[start + 1].args[2] == [0, 0]
    assert not rc8.arm_taken and not rc8.motor_on and rc8.slave_mode == 0
    assert rc8.live_handles() == {}
    assert not arm.is_connected
    with pytest.raises(BcapConnectionError, match="left is not connected"):
        arm.tool_position()
    with pytest.raises(BcapConnectionError, match="left is not connected"):
        arm.halt()
    arm.close()  # closing again is a no-op


def test_tool_position_is_curpos_in_the_table_frame(arm, rc8):
    # base x is table y (yaw 90°): base (100, 0, 300) mm is table origin + (0, 0.1, 0.3) m
    rc8.pose = [100.0, 0.0, 300.0, 180.0, 0.0, 180.0, 5.0]
    np.testing.assert_allclose(arm.tool_position(), [0.6, -0.1, 0.3], atol=1e-12)


def test_joints_are_curjnt_in_degrees(arm, rc8):
    rc8.joints = [10.0, -20.0, 95.5, 0.0, 85.0, 3.0]
    np.testing.assert_array_equal(arm.joints(), [10.0, -20.0, 95.5, 0.0, 85.0, 3.0])


def test_bad_moves_never_reach_the_controller(arm, rc8):
    # 4 cm in one 8 ms cycle is 5 m/s, over this arm's 3 m/s
    with pytest.raises(ValueError, match=r"5\.00 m/s between points exceeds max_tool_speed"):
        arm.stream(np.array([[0.6, -0.1, 0.3], [0.6, -0.06, 0.3]]))
    with pytest.raises(ValueError, match="finite"):
        arm.stream(np.array([[0.6, np.nan, 0.3]]))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        arm.stream(np.zeros((4, 2)))
    assert rc8.calls_to("Robot_Move") == []
    assert rc8.calls_to("Robot_Execute", "slvMove") == []


def test_stream_enters_slave_mode_once_and_sends_one_slvmove_per_point(arm, rc8):
    line = np.linspace([0.6, -0.1, 0.3], [0.6, 0.0, 0.3], 6)
    arm.stream(line[:3])
    arm.stream(line[3:])
    (change,) = rc8.calls_to("Robot_Execute", "slvChangeMode")
    assert change.args[2] == 0x201
    moves = rc8.calls_to("Robot_Execute", "slvMove")
    assert [m.args[2] for m in moves] == [arm.pose_for(p) for p in line]
    np.testing.assert_allclose(rc8.pose[:3], [200.0, 0.0, 300.0], atol=1e-9)


def test_stream_in_the_asynchronous_mode_paces_itself(rc8):
    with DensoArm(_config(rc8, slave_mode=0x101)) as arm:
        arm.stream(np.linspace([0.6, -0.1, 0.3], [0.6, -0.05, 0.3], 4))
        assert rc8.calls_to("Robot_Execute", "slvChangeMode")[0].args[2] == 0x101
        assert len(rc8.calls_to("Robot_Execute", "slvMove")) == 4


def test_a_point_refused_as_buffer_full_is_sent_again(arm, rc8):
    rc8.inject_hresult("slvMove", E_BUF_FULL, times=2)
    arm.stream(np.array([[0.6, -0.1, 0.3], [0.6, -0.09, 0.3]]))
    moves = rc8.calls_to("Robot_Execute", "slvMove")
    assert len(moves) == 4
    assert moves[0].args == moves[2].args


def test_a_point_accepted_with_the_buffer_full_is_not_sent_again(arm, rc8):
    rc8.inject_hresult("slvMove", S_BUF_FULL)
    arm.stream(np.array([[0.6, -0.1, 0.3], [0.6, -0.09, 0.3]]))
    assert len(rc8.calls_to("Robot_Execute", "slvMove")) == 2


def test_buffer_full_beyond_the_retries_raises(rc8):
    with DensoArm(_config(rc8, buffer_full_retries=1)) as arm:
        rc8.inject_hresult("slvMove", E_BUF_FULL, times=2)
        with pytest.raises(BcapError) as info:
            arm.stream(np.array([[0.6, -0.1, 0.3]]))
        assert info.value.hresult == E_BUF_FULL


def _in_thread(target):
    outcome: list[BaseException] = []

    def run():
        try:
            target()
        except BaseException as exc:
            outcome.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    return thread, outcome


def _wait_until(condition, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.002)


def test_a_halt_during_a_long_robot_move_does_not_wait_for_it(arm, rc8):
    """A 3 s Robot_Move holds the motion connection; the halt goes out on its own."""
    rc8.move_duration_s = 3.0
    pose = [arm.pose_for(np.array([0.6, -0.1, 0.3])), "P", "@E"]
    mover, outcome = _in_thread(lambda: arm.client.robot_move(arm._robot, 1, pose, "", 10.0))
    _wait_until(lambda: rc8.events_of("move_start"))
    arm.halt()
    mover.join(timeout=30)
    assert outcome == [] and not mover.is_alive()
    (halt,) = rc8.events_of("halt")
    (end,) = rc8.events_of("move_end")
    # the controller got the halt while the arm moved, and the halt is what ended the move
    # (a halt queued behind the move would arrive after its 3 s, on a finished move)
    assert halt.time < end.time and end.halted
    np.testing.assert_allclose(rc8.pose[:3], [350.0, 0.0, 450.0])  # stopped short of the goal


def test_a_halt_stops_a_stream_within_one_cycle(arm, rc8):
    points = np.linspace([0.6, -0.1, 0.3], [0.6, 0.1, 0.3], 375)  # 3 s at 8 ms
    streamer, outcome = _in_thread(lambda: arm.stream(points))
    _wait_until(lambda: len(rc8.calls_to("Robot_Execute", "slvMove")) >= 20)
    arm.halt()
    streamer.join(timeout=30)
    assert len(outcome) == 1 and isinstance(outcome[0], ArmHaltedError)
    (halt,) = rc8.calls_to("Robot_Halt")
    after = [c for c in rc8.calls_to("Robot_Execute", "slvMove") if c.time > halt.time]
    # at most the point already on its way when halt() ran
    assert len(after) <= 1
    assert rc8.slave_mode == 0


def test_a_guard_that_refuses_halts_the_stream_before_the_next_point(arm, rc8):
    points = np.linspace([0.6, -0.1, 0.3], [0.6, 0.0, 0.3], 100)
    sent = lambda: len(rc8.calls_to("Robot_Execute", "slvMove"))  # noqa: E731

    def guard():
        if sent() >= 7:
            raise RuntimeError("wrist force over the limit")

    with pytest.raises(RuntimeError, match="wrist force"):
        arm.stream(points, guard=guard)
    assert sent() == 7
    assert rc8.halts == 1 and rc8.slave_mode == 0
    # the arm streams again afterwards
    arm.stream(points[7:9])
    assert sent() == 9


def test_halt_from_another_thread_stops_a_stream(arm, rc8):
    points = np.linspace([0.6, -0.1, 0.3], [0.6, 0.1, 0.3], 2000)
    outcome: list[BaseException] = []

    def run():
        try:
            arm.stream(points)
        except BaseException as exc:
            outcome.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 5
    while len(rc8.calls_to("Robot_Execute", "slvMove")) < 3 and time.monotonic() < deadline:
        time.sleep(0.005)
    arm.halt()
    thread.join(timeout=5)
    assert not thread.is_alive()
    assert len(outcome) == 1 and isinstance(outcome[0], ArmHaltedError)
    assert rc8.halts == 1
    assert rc8.slave_mode == 0
    assert len(rc8.calls_to("Robot_Execute", "slvMove")) < len(points)
    # the arm streams again after a halt
    arm.stream(points[:2])
    assert rc8.slave_mode == 0x201


def test_a_connection_dropped_mid_stream_raises_and_close_does_not_hang(rc8):
    arm = DensoArm(_config(rc8))
    arm.connect()
    rc8.drop_after(4)
    with pytest.raises(BcapConnectionError, match="closed the b-CAP connection"):
        arm.stream(np.linspace([0.6, -0.1, 0.3], [0.6, 0.0, 0.3], 20))
    arm.close()
    assert not arm.client.connected


def test_a_failed_connect_releases_what_it_took(rc8):
    arm = DensoArm(_config(rc8, robot_name="Arm2"))
    with pytest.raises(BcapError) as info:
        arm.connect()
    assert info.value.hresult == E_CAO_OBJECT_NOTFOUND
    assert _names(rc8.calls)[-2:] == ["Controller_Disconnect", "ServiceStop"]
    assert rc8.live_handles() == {}
    assert not arm.client.connected


def test_read_joints_reads_curjnt_without_taking_the_arm_and_gives_everything_back(rc8):
    joints = read_joints(rc8.host, rc8.port, timeout_s=1.0)
    assert len(joints) == 6 and all(isinstance(j, float) for j in joints)
    assert _names(rc8.calls) == [
        *SESSION,
        "CurJnt",
        "Robot_Release",
        "Controller_Disconnect",
        "ServiceStop",
    ]
    assert rc8.live_handles() == {}


def test_read_joints_gives_everything_back_when_curjnt_or_the_robot_fails(rc8):
    rc8.inject_hresult("CurJnt", E_CAO_OBJECT_NOTFOUND)
    with pytest.raises(BcapError):
        read_joints(rc8.host, rc8.port, timeout_s=1.0)
    assert _names(rc8.calls)[-3:] == ["Robot_Release", "Controller_Disconnect", "ServiceStop"]
    assert rc8.live_handles() == {}
    with pytest.raises(BcapError) as info:
        read_joints(rc8.host, rc8.port, timeout_s=1.0, robot_name="Arm2")
    assert info.value.hresult == E_CAO_OBJECT_NOTFOUND
    assert _names(rc8.calls)[-3:] == ["Controller_GetRobot", "Controller_Disconnect", "ServiceStop"]
    assert rc8.live_handles() == {}


def test_connect_to_nothing_raises_a_clear_error(rc8):
    config = _config(rc8)
    rc8.stop()
    with pytest.raises(BcapConnectionError, match="cannot reach the b-CAP controller"):
        DensoArm(config).connect()


def test_the_config_refuses_what_cannot_work(rc8):
    with pytest.raises(ValidationError, match="0x202 does not stream P poses"):
        _config(rc8, slave_mode=0x202)
    with pytest.raises(ValidationError, match="max_tool_speed_m_s"):
        DensoArmConfig(host="127.0.0.1", base_origin_m=(0, 0, 0), figure=5)
    with pytest.raises(ValidationError, match="ext_speed_percent"):
        _config(rc8, ext_speed_percent=150)
    with pytest.raises(ValidationError, match="extra"):
        _config(rc8, speeed=3)


class _Stub:
    """A gripper, sensor or camera that does nothing (only the arms matter here)."""

    def __init__(self, name: str) -> None:
        self.name, self.is_connected = name, True

    def connect(self) -> None: ...
    def close(self) -> None: ...
    def bias(self) -> None: ...


class _ForceAfter(_Stub):
    """A wrist sensor that reads 40 N once ``rc8`` got ``points`` slvMoves."""

    def __init__(self, name: str, rc8: FakeRC8, points: int) -> None:
        super().__init__(name)
        self.rc8, self.points, self.crossed_at = rc8, points, None

    def read(self) -> Wrench:
        over = len(self.rc8.calls_to("Robot_Execute", "slvMove")) >= self.points
        if over and self.crossed_at is None:
            self.crossed_at = time.monotonic()
        return Wrench(0.0, 0.0, 40.0 if over else 0.0, 0.0, 0.0, 0.0)


def test_a_cell_on_two_controllers_stops_both_arms_within_one_cycle_of_the_force_limit():
    with FakeRC8() as left_rc8, FakeRC8() as right_rc8:
        left = DensoArm(_config(left_rc8, name="left", base_origin_m=(0.3, -0.2, 0.0)))
        right = DensoArm(_config(right_rc8, name="right", base_origin_m=(0.9, -0.2, 0.0)))
        sensor = _ForceAfter("ft-left", left_rc8, points=30)
        square = [[0, 0], [1, 0], [1, 1], [0, 1]]
        cell = Cell(
            left_arm=left,
            right_arm=right,
            left_gripper=_Stub("hand-left"),
            right_gripper=_Stub("hand-right"),
            left_ft=sensor,
            right_ft=_ForceAfter("ft-right", left_rc8, points=10**9),
            camera=_Stub("camera"),
            calibration=fit_homography(square, square),
            executor=ThreadedExecutor(left, right),
        )
        left.connect()
        right.connect()
        try:
            lp, rp = left.tool_position(), right.tool_position()
            ahead = np.array([0.0, 0.1, 0.0])
            traj = plan_move(lp, rp, lp + ahead, rp + ahead, 0.1, left.cycle_s)
            assert len(traj) > 100
            with pytest.raises(ForceAbort, match=r"40\.0 N"):
                cell.move(traj)
        finally:
            left.close()
            right.close()
    left_moves = left_rc8.calls_to("Robot_Execute", "slvMove")
    right_moves = right_rc8.calls_to("Robot_Execute", "slvMove")
    # the left arm got the point that raised the force and not one more; the right arm at
    # most the point its thread was sending when the limit was read
    assert len(left_moves) == 30
    assert sum(c.time > sensor.crossed_at for c in left_moves) == 0
    assert sum(c.time > sensor.crossed_at for c in right_moves) <= 1
    assert left_rc8.halts >= 1 and right_rc8.halts >= 1
