"""DENSO RC8 devices over b-CAP: the arm (``DensoArm``) and the hand-I/O gripper.

The cell's arms are two DENSO VS087 on RC8 controllers (paper, Sec. V-A). ``DensoArm``
implements the ``Arm`` protocol over two b-CAP connections. The motion connection starts
the b-CAP service, connects the controller through the provider ``CaoProv.DENSO.VRC``,
takes the robot ``Arm``, takes the arm (TakeArm), turns the motor on and sets the external
speed (ExtSpeed); trajectories are streamed on it in slave mode (slvChangeMode, then one
slvMove per 8 ms controller cycle); on close it leaves slave mode, turns the motor off,
gives the arm back and releases every handle. The halt connection, opened first, holds only
a robot handle and carries nothing but Robot_Halt, so that a halt never waits behind a call
in progress on the motion connection (a b-CAP connection answers one call at a time).
Tool points come in the table frame in metres and go to the controller in the robot base
frame in millimetres, through the base origin and yaw of the arm's config.
``DensoHandGripper`` implements ``Gripper`` through the controller's hand I/O, read and
written as b-CAP controller variables (Controller_GetVariable, then Variable_GetValue /
Variable_PutValue), with configurable variable names.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from robot_client.devices import Guard
from robot_client.drivers.bcap import (
    E_BUF_FULL,
    BcapClient,
    BcapConnectionError,
    BcapError,
    BcapException,
)

log = logging.getLogger(__name__)

PROVIDER = "CaoProv.DENSO.VRC"
DEFAULT_PORT = 5007

# slvChangeMode argument: the pose type in the low nibble, the mode above it (b-CAP guide).
SLAVE_OFF = 0x000
SLAVE_POSE_P = 0x001
SLAVE_MODE_ASYNC = 0x100  # mode 1: slvMove answers at once
SLAVE_MODE_SYNC = 0x200  # mode 2: slvMove answers once the controller took the point
# The modes that stream P poses (this driver sends tool points, not joints).
SLAVE_P_MODES = (SLAVE_POSE_P, SLAVE_MODE_ASYNC | SLAVE_POSE_P, SLAVE_MODE_SYNC | SLAVE_POSE_P)

# TakeArm's parameter is [<arm group>, <keep>] (RC8 Provider User's Guide, Robot_Execute
# "TakeArm", https://www.fa-manuals.denso-wave.com/subfolder/jp/usermanuals/img/001511/
# RC8_ProvGuide_ja.pdf; its text quoted in ShoheiKobata/orin_bcap_python_samples#1): keep 0
# sets the internal speed to 100 and the current tool and work numbers to 0, keep 1 leaves
# them as they are; 0 when left out. The cell sends [0, 0]:
# - group 0 is the arm group of the robot's own axes (arm groups exist for extended joints,
#   DENSORobot/denso_robot_ros#54); a VS087 of this cell has none;
# - keep 0, because this driver streams poses in the robot base frame (Work 0, the frame
#   base_origin_m and base_yaw_deg describe) for the TCP of the tool it selects itself just
#   after (``tool``), so that a work or tool number left set by a pendant program or an
#   earlier client cannot shift every point it sends. DENSO's ROS driver sends [group, 1]
#   because it takes and gives the arm around every single command (ExecMove, ExecSpeed,
#   ExecChange each TakeArm ... GiveArm) and must keep the speed and tool the previous one
#   set; this driver takes the arm once per connection and holds it until ``close``.
TAKEARM_PARAM = (0, 0)


class ArmHaltedError(RuntimeError):
    """A stream was stopped by ``halt()`` before its last point."""


class DensoArmConfig(BaseModel):
    """One RC8 arm of the cell. The fields without defaults differ from cell to cell."""

    model_config = ConfigDict(extra="forbid")

    name: str = "arm"
    host: str = Field(description="The RC8's address")
    port: int = Field(DEFAULT_PORT, ge=1, le=65535)
    timeout_s: float = Field(2.0, gt=0, description="Reply timeout of one b-CAP call")
    provider: str = PROVIDER
    machine: str = "localhost"
    robot_name: str = "Arm"
    cycle_s: float = Field(0.008, gt=0, description="The controller's slave-mode cycle")
    ext_speed_percent: float = Field(20.0, gt=0, le=100, description="ExtSpeed speed")
    ext_accel_percent: float = Field(20.0, gt=0, le=100, description="ExtSpeed acceleration")
    ext_decel_percent: float = Field(20.0, gt=0, le=100, description="ExtSpeed deceleration")
    max_tool_speed_m_s: float = Field(
        gt=0, description="Fastest tool speed a stream may command: faster points are refused"
    )
    base_origin_m: tuple[float, float, float] = Field(
        description="The robot base frame's origin in the table frame"
    )
    base_yaw_deg: float = Field(0.0, description="Rotation of the base frame about table z")
    tool_orientation_deg: tuple[float, float, float] = Field(
        (180.0, 0.0, 180.0), description="Rx, Ry, Rz of the tool in the base frame: pointing down"
    )
    figure: int = Field(description="RC8 figure (arm configuration) of the working poses")
    tool: int = Field(
        0,
        ge=0,
        le=63,
        description="The controller's tool number whose TCP is the grasp point (set on the "
        "pendant); 0 is the flange. Selected with Robot_Change after TakeArm resets it to 0",
    )
    slave_mode: int = Field(
        SLAVE_MODE_SYNC | SLAVE_POSE_P,
        description="slvChangeMode argument: 0x201 (controller-paced), 0x101 or 0x001",
    )
    buffer_full_retries: int = Field(
        3, ge=0, description="Cycles to resend a point the controller refused as E_BUF_FULL"
    )

    @field_validator("slave_mode")
    @classmethod
    def _streams_p_poses(cls, mode: int) -> int:
        if mode not in SLAVE_P_MODES:
            allowed = ", ".join(f"0x{m:03X}" for m in SLAVE_P_MODES)
            raise ValueError(f"slave_mode 0x{mode:03X} does not stream P poses; use {allowed}")
        return mode


class _ControllerSession:
    """One b-CAP connection with the service started and the controller connected."""

    def __init__(self, host: str, port: int, timeout_s: float, provider: str, machine: str):
        self.client = BcapClient(host, port, timeout_s)
        self.provider, self.machine = provider, machine
        self.controller: int | None = None
        self._service_started = False

    def open(self) -> int:
        """Connect, start the service and connect the controller; its handle."""
        self.client.connect()
        try:
            self.client.service_start("")
            self._service_started = True
            controller = self.client.controller_connect("", self.provider, self.machine, "")
        except BcapException:
            self.close_quietly(())
            raise
        self.controller = controller
        return controller

    def close(self, steps: Sequence[tuple[bool, Callable[[], Any]]]) -> None:
        """Run the ``(needed, step)`` releases, then disconnect and stop the service.

        Every step runs while the connection lives, even after one failed, so that as much
        as possible is given back; the first failure is raised at the end.
        """
        if not self.client.connected:
            self.controller, self._service_started = None, False
            return
        controller = self.controller
        pending = [*steps]
        if controller is not None:
            pending.append((True, lambda: self.client.controller_disconnect(controller)))
        pending.append((self._service_started, self.client.service_stop))
        first_error: BcapException | None = None
        for needed, step in pending:
            if not needed or not self.client.connected:
                continue
            try:
                step()
            except BcapException as exc:
                first_error = first_error or exc
        self.controller, self._service_started = None, False
        self.client.close()
        if first_error is not None:
            raise first_error

    def close_quietly(self, steps: Sequence[tuple[bool, Callable[[], Any]]]) -> None:
        """``close`` on a failure path: the failure being raised is the one to report."""
        try:
            self.close(steps)
        except BcapException:
            self.client.close()


class DensoArm:
    """An RC8 arm as an ``Arm`` (see the module docstring)."""

    def __init__(self, config: DensoArmConfig):
        self.config = config
        self.name = config.name
        self.cycle_s = config.cycle_s
        self._session = _ControllerSession(
            config.host, config.port, config.timeout_s, config.provider, config.machine
        )
        self._halt_session = _ControllerSession(
            config.host, config.port, config.timeout_s, config.provider, config.machine
        )
        self._robot: int | None = None
        self._halt_robot: int | None = None
        self._taken = False
        self._motor_on = False
        self._in_slave_mode = False
        self._halt = threading.Event()
        self._state_lock = threading.Lock()
        self._motion = threading.Lock()  # held while a stream runs
        yaw = math.radians(config.base_yaw_deg)
        # Columns: the base frame's axes written in the table frame.
        self._base_rotation = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1]]
        )
        self._base_origin = np.asarray(config.base_origin_m, dtype=float)

    @property
    def client(self) -> BcapClient:
        return self._session.client

    # frames
    def table_to_base_mm(self, position: np.ndarray) -> np.ndarray:
        return 1000.0 * self._base_rotation.T @ (np.asarray(position, float) - self._base_origin)

    def base_mm_to_table(self, position_mm: np.ndarray) -> np.ndarray:
        return self._base_origin + self._base_rotation @ (np.asarray(position_mm, float) / 1000.0)

    def pose_for(self, position: np.ndarray) -> list[float]:
        """The RC8 P pose [x, y, z (mm), Rx, Ry, Rz (deg), figure] of a table-frame point."""
        xyz = self.table_to_base_mm(position)
        return [*map(float, xyz), *self.config.tool_orientation_deg, float(self.config.figure)]

    # lifecycle
    @property
    def is_connected(self) -> bool:
        return self._robot is not None and self.client.connected

    def connect(self) -> None:
        """The halt connection (ServiceStart, Controller_Connect, Controller_GetRobot), then
        the motion connection: the same, TakeArm, Robot_Change to the tool (unless 0), Motor
        on, ExtSpeed."""
        if self._robot is not None:
            return
        cfg, client = self.config, self.client
        self._open_halt_session()
        try:
            controller = self._session.open()
        except BcapException:
            self._halt_session.close_quietly(self._halt_release_steps())
            raise
        try:
            self._robot = client.controller_get_robot(controller, cfg.robot_name, "")
            client.robot_execute(self._robot, "TakeArm", TAKEARM_PARAM)
            self._taken = True
            if cfg.tool != 0:
                client.robot_change(self._robot, f"Tool{cfg.tool}")
            client.robot_execute(self._robot, "Motor", [1, 0])
            self._motor_on = True
            client.robot_execute(
                self._robot,
                "ExtSpeed",
                [cfg.ext_speed_percent, cfg.ext_accel_percent, cfg.ext_decel_percent],
            )
        except BcapException:
            self._session.close_quietly(self._release_steps())
            self._halt_session.close_quietly(self._halt_release_steps())
            raise

    def _open_halt_session(self) -> None:
        session = self._halt_session
        controller = session.open()
        try:
            self._halt_robot = session.client.controller_get_robot(
                controller, self.config.robot_name, ""
            )
        except BcapException:
            session.close_quietly(())
            raise

    def _halt_release_steps(self) -> list[tuple[bool, Callable[[], Any]]]:
        robot, client = self._halt_robot, self._halt_session.client
        self._halt_robot = None
        if robot is None:
            return []
        return [(True, lambda: client.robot_release(robot))]

    def _release_steps(self) -> list[tuple[bool, Callable[[], Any]]]:
        robot, client = self._robot, self.client
        steps: list[tuple[bool, Callable[[], Any]]] = []
        if robot is not None:  # the mode, motor and arm flags are only set with a robot
            steps = [
                (
                    self._in_slave_mode,
                    lambda: client.robot_execute(robot, "slvChangeMode", SLAVE_OFF),
                ),
                (self._motor_on, lambda: client.robot_execute(robot, "Motor", [0, 0])),
                (self._taken, lambda: client.robot_execute(robot, "GiveArm", None)),
                (True, lambda: client.robot_release(robot)),
            ]
        self._robot, self._taken, self._motor_on, self._in_slave_mode = None, False, False, False
        return steps

    def close(self) -> None:
        """Leave slave mode, Motor off, GiveArm, Robot_Release, disconnect, ServiceStop; then
        the halt connection's Robot_Release, disconnect, ServiceStop. Both are closed even if
        the first fails; the first failure is raised."""
        try:
            self._session.close(self._release_steps())
        finally:
            self._halt_session.close(self._halt_release_steps())

    def __enter__(self) -> DensoArm:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _robot_handle(self) -> int:
        if self._robot is None:
            raise BcapConnectionError(f"{self.name} is not connected: call connect() first")
        return self._robot

    # readings
    def joints(self) -> np.ndarray:
        """Current joint angles in degrees, as CurJnt gives them."""
        return np.asarray(self.client.robot_execute(self._robot_handle(), "CurJnt"), dtype=float)

    def tool_position(self) -> np.ndarray:
        """Current tool point (3,) in the table frame, metres (from CurPos)."""
        pose = self.client.robot_execute(self._robot_handle(), "CurPos")
        return self.base_mm_to_table(np.asarray(pose[:3], dtype=float))

    # motion
    def _set_slave_mode(self, on: bool) -> None:
        with self._state_lock:
            if self._in_slave_mode == on:
                return
            mode = self.config.slave_mode if on else SLAVE_OFF
            self.client.robot_execute(self._robot_handle(), "slvChangeMode", mode)
            self._in_slave_mode = on

    def stream(self, positions: np.ndarray, guard: Guard | None = None) -> None:
        """Follow table-frame points (N, 3), one slvMove per controller cycle.

        Slave mode is entered on the first call and kept between calls, so that a trajectory
        streamed in chunks runs without a pause; ``halt`` and ``close`` leave it. In the
        synchronous mode (the default) the controller's replies pace the stream; in the
        asynchronous one the client sleeps to the cycle itself. ``guard`` is called before
        every slvMove (a resent point included); what it raises halts the arm, leaves slave
        mode and propagates. A ``halt`` from another thread ends the stream before its next
        point with ``ArmHaltedError``.
        """
        points = _checked_points(positions, (-1, 3))
        speeds = np.linalg.norm(np.diff(points, axis=0), axis=1) / self.cycle_s
        if speeds.size and speeds.max() > self.config.max_tool_speed_m_s:
            raise ValueError(
                f"{self.name}: a stream at {speeds.max():.2f} m/s between points exceeds "
                f"max_tool_speed_m_s {self.config.max_tool_speed_m_s}"
            )
        robot = self._robot_handle()
        with self._motion:
            self._halt.clear()
            try:
                self._stream_points(robot, points, guard)
            except ArmHaltedError:
                self._leave_slave_mode_quietly()
                raise

    def _stream_points(self, robot: int, points: np.ndarray, guard: Guard | None) -> None:
        self._set_slave_mode(True)
        paced_by_controller = bool(self.config.slave_mode & SLAVE_MODE_SYNC)
        next_time = time.monotonic()
        for index, point in enumerate(points):
            pose = self.pose_for(point)
            for attempt in range(self.config.buffer_full_retries + 1):
                if self._halt.is_set():
                    raise ArmHaltedError(f"{self.name} halted at point {index} of {len(points)}")
                if guard is not None:
                    try:
                        guard()
                    except BaseException:
                        self._halt.set()
                        self._send_halt_quietly()
                        self._leave_slave_mode_quietly()
                        raise
                try:
                    self.client.robot_execute(robot, "slvMove", pose)
                    break
                except BcapError as exc:
                    if self._halt.is_set():
                        raise ArmHaltedError(f"{self.name} halted while streaming") from exc
                    if exc.hresult != E_BUF_FULL or attempt == self.config.buffer_full_retries:
                        raise
                    time.sleep(self.cycle_s)
            if not paced_by_controller:
                next_time += self.cycle_s
                time.sleep(max(0.0, next_time - time.monotonic()))

    def halt(self) -> None:
        """Stop now, from any thread: Robot_Halt on the halt connection, which no other call
        holds, and a stream in progress ends before its next point (``ArmHaltedError``).

        Slave mode is left here when no stream runs, and by the stream on its way out when
        one does, so that ``halt`` never waits for the motion connection.
        """
        self._halt.set()
        if self._halt_robot is None:
            raise BcapConnectionError(f"{self.name} is not connected: call connect() first")
        self._halt_session.client.robot_halt(self._halt_robot, "")
        if self._motion.acquire(blocking=False):
            try:
                self._set_slave_mode(False)
            finally:
                self._motion.release()

    def _send_halt_quietly(self) -> None:
        try:
            if self._halt_robot is not None:
                self._halt_session.client.robot_halt(self._halt_robot, "")
        except BcapException as exc:  # the guard's failure is the one to report
            log.warning("%s: Robot_Halt failed: %s", self.name, exc)

    def _leave_slave_mode_quietly(self) -> None:
        try:
            self._set_slave_mode(False)
        except BcapException as exc:
            log.warning("%s: leaving slave mode failed: %s", self.name, exc)


def _checked_points(points: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``points`` as floats of ``shape`` (-1: any length), finite, or a clear ValueError."""
    wanted = "(N, 3)" if shape == (-1, 3) else str(shape)
    try:
        array = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"expected points of shape {wanted}: {exc}") from exc
    fits = array.ndim == len(shape) and all(
        s in (-1, a) for s, a in zip(shape, array.shape, strict=True)
    )
    if not fits:
        raise ValueError(f"expected points of shape {wanted}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("points must be finite")
    return array


class DensoHandGripperConfig(BaseModel):
    """A gripper wired to an RC8's hand I/O; the variables are named as the controller names
    them (``IO64`` is hand output 64)."""

    model_config = ConfigDict(extra="forbid")

    name: str = "gripper"
    host: str = Field(description="The RC8's address")
    port: int = Field(DEFAULT_PORT, ge=1, le=65535)
    timeout_s: float = Field(2.0, gt=0)
    provider: str = PROVIDER
    machine: str = "localhost"
    close_variable: str = Field("IO64", description="Output that closes the fingers when on")
    open_variable: str | None = Field(
        "IO65", description="Output that opens the fingers when on; None for a single line"
    )
    holding_variable: str = Field("IO48", description="Input that says something is gripped")
    holding_level: bool = Field(True, description="The input's level that means holding")
    settle_s: float = Field(0.3, ge=0, description="Time for the fingers to move")


class DensoHandGripper:
    """A ``Gripper`` driven through RC8 hand-I/O variables; ``connect()`` and ``close()``
    open and release the b-CAP session."""

    def __init__(self, config: DensoHandGripperConfig):
        self.config = config
        self.name = config.name
        self._session = _ControllerSession(
            config.host, config.port, config.timeout_s, config.provider, config.machine
        )
        self._variables: dict[str, int] = {}

    @property
    def client(self) -> BcapClient:
        return self._session.client

    @property
    def is_connected(self) -> bool:
        return bool(self._variables) and self.client.connected

    def connect(self) -> None:
        """Open the session and take a handle on each configured variable."""
        if self._variables:
            return
        cfg = self.config
        controller = self._session.open()
        names = [cfg.close_variable, cfg.holding_variable]
        if cfg.open_variable is not None:
            names.append(cfg.open_variable)
        try:
            for name in names:
                self._variables[name] = self.client.controller_get_variable(controller, name, "")
        except BcapException:
            self._session.close_quietly(self._release_steps())
            raise

    def _release_steps(self) -> list[tuple[bool, Callable[[], Any]]]:
        client = self.client
        steps: list[tuple[bool, Callable[[], Any]]] = [
            (True, partial(client.variable_release, handle)) for handle in self._variables.values()
        ]
        self._variables = {}
        return steps

    def close(self) -> None:
        """Release the variables, disconnect the controller and stop the service."""
        self._session.close(self._release_steps())

    def __enter__(self) -> DensoHandGripper:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _handle(self, name: str) -> int:
        if name not in self._variables:
            raise BcapConnectionError(f"{self.name} is not connected: call connect() first")
        return self._variables[name]

    def _drive(self, closing: bool) -> None:
        cfg = self.config
        # Drop the opposite line first, so that the two outputs are never on together.
        if cfg.open_variable is not None:
            first, second = (
                (cfg.open_variable, cfg.close_variable)
                if closing
                else (cfg.close_variable, cfg.open_variable)
            )
            self.client.variable_put_value(self._handle(first), False)
            self.client.variable_put_value(self._handle(second), True)
        else:
            self.client.variable_put_value(self._handle(cfg.close_variable), closing)
        if cfg.settle_s > 0:
            time.sleep(cfg.settle_s)

    def release(self) -> None:
        """Open the fingers."""
        self._drive(closing=False)

    def grip(self) -> bool:
        """Close the fingers; True if the holding input says something is gripped."""
        self._drive(closing=True)
        return self.is_holding()

    def is_holding(self) -> bool:
        value = self.client.variable_get_value(self._handle(self.config.holding_variable))
        return bool(value) == self.config.holding_level


def read_joints(
    host: str, port: int = DEFAULT_PORT, timeout_s: float = 2.0, robot_name: str = "Arm"
) -> list[float]:
    """The arm's joints in degrees, without taking the arm: ServiceStart, Controller_Connect,
    Controller_GetRobot, Robot_Execute("CurJnt"), then Robot_Release, disconnect, ServiceStop."""
    session = _ControllerSession(host, port, timeout_s, PROVIDER, "localhost")
    controller = session.open()
    try:
        robot = session.client.controller_get_robot(controller, robot_name, "")
    except BcapException:
        session.close_quietly(())
        raise
    release = [(True, lambda: session.client.robot_release(robot))]
    try:
        joints = session.client.robot_execute(robot, "CurJnt")
    except BcapException:
        session.close_quietly(release)
        raise
    session.close(release)
    if not isinstance(joints, list) or not all(isinstance(j, int | float) for j in joints):
        raise BcapException(f"CurJnt answered {joints!r}, not a list of angles")
    return [float(j) for j in joints]
