"""A fake DENSO RC8 controller that speaks b-CAP on a loopback TCP socket, for the tests.

It runs in a thread, answers the calls the DENSO drivers make, and those DENSO's own
clients (DENSORobot/orin_bcap, C and Python) and ROS driver (denso_robot_core) make for the
same primitives, in the forms they send them, and behaves like a controller where it
matters to a driver: it hands out handles as VT_I4 (the only type DENSO's C client copies
a handle from) and takes them back as VT_I4 or VT_UI4 (the ROS driver sends UI4), refuses a
move (Robot_Move, slvChangeMode, slvMove) with a negative HRESULT unless the arm is taken
(TakeArm) and the motor is on, refuses slvMove outside slave mode, and in the synchronous
slave mode (mode 2) answers each slvMove at its next 8 ms cycle. TakeArm takes
``[group, keep]`` (either may be left out: 0); keep 0 sets the internal speed to 100 and
the current tool and work to 0, keep 1 leaves them (RC8 provider guide). Robot_Move takes a
pose as text (``"@E P(x, y, z, rx, ry, rz, fig)"``), as ``[values, "P", "@E"]`` (DENSO's
Python samples) or as ``[R4/R8 values, I4 type, I4 pass]`` (the ROS driver; type P 0,
T 1, J 2, V 3; pass @P -1, @E -2, @n n); T and V poses are refused (no kinematics here).
Robot_GetVariable gives handles on ``@CURRENT_POSITION``, ``@CURRENT_ANGLE``,
``@SERVO_ON``, ``@SPEED`` and ``@EXTSPEED``, read with Variable_GetValue;
Controller_GetRobotNames, Controller_GetVariableNames and Robot_GetVariableNames list
names (an empty list as VT_EMPTY); Robot_Speed (axis -1: the internal speed) and
Robot_Change (``Tool<n>``, ``Work<n>``) need the arm taken. Refusals use the HRESULTs of
DENSO's headers (E_HANDLE, E_INVALIDARG, E_CAO_OBJECT_NOTFOUND, E_CAO_NOT_WRITABLE,
E_NOTIMPL for a function it lacks, E_INVALID_CMD_NAME for a command it lacks). It keeps the
current joints, the current pose and the I/O variables, and records every call. Faults are
injected through attributes: ``interim_replies`` (S_EXECUTING replies sent before each final
one, ``interim_interval_s`` apart), ``reply_delay_s`` (a wait before each final reply),
``drop_after(n)`` (close the connection on the n-th next request, unanswered) and
``inject_hresult(name, hresult)`` (answer the next calls of a function or Robot_Execute
command with that HRESULT instead of executing them). It has no kinematics: a P move sets
the pose, a J move the joints, each leaving the other as it was. A Robot_Move takes
``move_duration_s`` (0: it answers at once); a Robot_Halt, on any connection, ends it early
and the halted move leaves the pose as it was. Every request is stamped with its
``time.monotonic()`` arrival, and ``events`` lists, stamped the same way, each move's start
and end and each halt, so that a test can tell which came first.
"""

from __future__ import annotations

import re
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from robot_client.drivers.bcap import (
    E_ACCESSDENIED,
    E_CAO_NOT_WRITABLE,
    E_CAO_OBJECT_NOTFOUND,
    E_CAO_PROV_INVALID,
    E_HANDLE,
    E_INVALID_CMD_NAME,
    E_INVALIDARG,
    E_MOTOR_OFF,
    E_NOTIMPL,
    E_SLVMODE_OFF,
    S_EXECUTING,
    BcapException,
    FuncId,
    Packet,
    PacketStream,
    Variant,
    VarType,
    as_variant,
    function_name,
    to_signed_hresult,
)
from robot_client.fakes.tcp import LoopbackServer

PROVIDER = "CaoProv.DENSO.VRC"
ROBOT_NAME = "Arm"
# What the fake answers when a motion is asked of an arm that was not taken with TakeArm.
E_ARM_NOT_TAKEN = E_ACCESSDENIED

SLAVE_POSE_TYPE_MASK = 0x000F
SLAVE_POSE_P = 0x0001
SLAVE_POSE_J = 0x0002
SLAVE_MODE_SYNC = 0x0200  # mode 2 answers each slvMove at the controller's cycle

# Robot_Move's pose type as an I4 (denso_robot_core's PoseData.type): P, T, J, V.
POSE_TYPES = {0: "P", 1: "T", 2: "J", 3: "V"}
# Robot_Move's interpolation (comp): 1 PTP, 2 CP (linear), 3 arc, 4 free curve.
MOVE_COMPS = (1, 2, 3, 4)
ARM_GROUPS = (0,)  # arm group 0: the robot's own axes, the only group a plain VS087 has
ROBOT_VARIABLES = ("@CURRENT_POSITION", "@CURRENT_ANGLE", "@SERVO_ON", "@SPEED", "@EXTSPEED")
_WRITABLE_ROBOT_VARIABLES = ("@SERVO_ON",)

_POSE_TEXT = re.compile(r"^\s*(?:@(?:P|E|\d+)\s+)?([PJTV])\s*\(([^)]*)\)\s*$", re.IGNORECASE)
_PASS_TEXT = re.compile(r"^\s*@(P|E|\d+)\s*$", re.IGNORECASE)
_TOOL_WORK = re.compile(r"^(Tool|Work)(\d{1,2})$", re.IGNORECASE)


class _Refusal(Exception):
    def __init__(self, hresult: int):
        self.hresult = hresult


@dataclass(frozen=True)
class Call:
    """One request the fake received: the function's name, its arguments as Python values,
    the packet's serial, the command for Robot_Execute, and the name of the object whose
    handle is the first argument (a variable, the robot), if it is one."""

    function: str
    args: list[Any]
    serial: int
    command: str | None = None
    target: str | None = None
    time: float = 0.0


@dataclass(frozen=True)
class Event:
    """What the fake robot did, and when (``time.monotonic()``): ``move_start``,
    ``move_end`` (``halted`` when a Robot_Halt ended it early) or ``halt``."""

    kind: str
    time: float
    halted: bool = False


class FakeRC8:
    """The fake controller; use as a context manager, or ``start()`` and ``stop()``.

    It listens on 127.0.0.1 at ``port``; 0 (the tests') takes a free one.
    """

    def __init__(
        self,
        joints: tuple[float, ...] = (0.0, 0.0, 90.0, 0.0, 90.0, 0.0),
        pose: tuple[float, ...] = (350.0, 0.0, 450.0, 180.0, 0.0, 180.0, 5.0),
        variables: dict[str, Any] | None = None,
        cycle_s: float = 0.008,
        port: int = 0,
    ):
        self.joints = list(joints)
        self.pose = list(pose)
        self.variables: dict[str, Variant] = {
            name: as_variant(value) for name, value in (variables or {}).items()
        }
        self.cycle_s = cycle_s
        self.interim_replies = 0
        self.interim_interval_s = 0.0
        self.reply_delay_s = 0.0
        self.calls: list[Call] = []
        self.arm_taken = False
        self.arm_group: int | None = None
        self.motor_on = False
        self.slave_mode = 0
        self.ext_speed: list[float] | None = None
        self.internal_speed = 100.0  # Robot_Speed(-1, s); TakeArm with keep 0 resets it
        self.axis_speeds: dict[int, float] = {}
        self.tool = 0
        self.work = 0
        self.halts = 0
        self.move_duration_s = 0.0
        self.events: list[Event] = []
        self._halt_signal = threading.Event()
        self._drop_countdown: int | None = None
        self._injected: dict[str, list[int]] = {}
        self._handles: dict[int, tuple[str, str]] = {}
        self._next_handle = 1
        self._slave_epoch = 0.0
        self._lock = threading.RLock()
        self._tcp = LoopbackServer("fake RC8", self._serve, configure=_no_delay, port=port)

    # lifecycle
    @property
    def host(self) -> str:
        return "127.0.0.1"

    @property
    def port(self) -> int:
        return self._tcp.port

    def start(self) -> FakeRC8:
        self._tcp.start()
        return self

    def stop(self) -> None:
        self._tcp.stop()

    def __enter__(self) -> FakeRC8:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drop_after(self, n_requests: int) -> None:
        """Close the connection on the ``n_requests``-th next request, without answering it."""
        if n_requests < 1:
            raise ValueError("n_requests counts from 1")
        with self._lock:
            self._drop_countdown = n_requests

    def inject_hresult(self, name: str, hresult: int, times: int = 1) -> None:
        """Answer the next ``times`` calls of ``name`` (a function such as ``Robot_Move``, or a
        Robot_Execute command such as ``slvMove``) with ``hresult``, without executing them."""
        with self._lock:
            self._injected.setdefault(name, []).extend([hresult] * times)

    def set_variable(self, name: str, value: Any) -> None:
        """Set (or create) a controller variable, as the hand's wiring would."""
        with self._lock:
            self.variables[name] = as_variant(value)

    def calls_to(self, function: str, command: str | None = None) -> list[Call]:
        with self._lock:
            return [
                c
                for c in self.calls
                if c.function == function and (command is None or c.command == command)
            ]

    def events_of(self, kind: str) -> list[Event]:
        with self._lock:
            return [e for e in self.events if e.kind == kind]

    def live_handles(self) -> dict[int, tuple[str, str]]:
        """Handles not yet released: handle → (kind, name)."""
        with self._lock:
            return dict(self._handles)

    # serving
    def _serve(self, conn: socket.socket) -> None:
        stream = PacketStream(conn)
        try:
            while self._tcp.running:
                request = stream.receive(None)
                with self._lock:
                    if self._drop_countdown is not None:
                        self._drop_countdown -= 1
                        if self._drop_countdown == 0:
                            self._drop_countdown = None
                            return
                    interim, gap = self.interim_replies, self.interim_interval_s
                    delay = self.reply_delay_s
                for _ in range(interim):
                    stream.send(Packet(request.serial, S_EXECUTING))
                    if gap > 0:
                        time.sleep(gap)
                if delay > 0:
                    time.sleep(delay)
                stream.send(self._answer(request))
        except BcapException:
            return  # the client went away or sent garbage: end this connection, as an RC8 does

    def _answer(self, request: Packet) -> Packet:
        received = time.monotonic()
        args = [a.to_python() for a in request.args]
        if args and isinstance(args[0], int) and not isinstance(args[0], bool):
            args[0] = args[0] & 0xFFFFFFFF  # a handle, sent as I4 or UI4: the same 32 bits
        name = function_name(request.code)
        command = args[1] if request.code == FuncId.ROBOT_EXECUTE and len(args) > 1 else None
        with self._lock:
            entry = self._handles.get(args[0]) if args and isinstance(args[0], int) else None
            target = entry[1] if entry else None
            self.calls.append(Call(name, args, request.serial, command, target, received))
            injected = self._injected.get(command or name)
            if injected:
                return Packet(request.serial, to_signed_hresult(injected.pop(0)))
        try:
            result = self._dispatch(request.code, args)
        except _Refusal as refusal:
            return Packet(request.serial, to_signed_hresult(refusal.hresult))
        if isinstance(result, _Paced):
            result = result.wait()
        if result is _VOID:
            return Packet(request.serial, 0)
        return Packet(request.serial, 0, (as_variant(result),))

    def _handle(self, value: Any, *kinds: str) -> tuple[str, str]:
        with self._lock:
            entry = self._handles.get(value) if isinstance(value, int) else None
        if entry is None or entry[0] not in kinds:
            raise _Refusal(E_HANDLE)
        return entry

    def _new_handle(self, kind: str, name: str) -> Variant:
        with self._lock:
            handle = self._next_handle
            self._next_handle += 1
            self._handles[handle] = (kind, name)
        # VT_I4, as DENSO's clients send handles: their C client copies a result only then.
        return Variant(VarType.I4, handle)

    def _release(self, value: Any, *kinds: str) -> object:
        self._handle(value, *kinds)
        with self._lock:
            del self._handles[value]
        return _VOID

    def _dispatch(self, code: int, args: list[Any]) -> Any:
        if code in (FuncId.SERVICE_START, FuncId.SERVICE_STOP):
            return _VOID
        if code == FuncId.CONTROLLER_CONNECT:
            _arity(args, 4)
            if args[1] != PROVIDER:
                raise _Refusal(E_CAO_PROV_INVALID)
            return self._new_handle("controller", args[0])
        if code == FuncId.CONTROLLER_DISCONNECT:
            return self._release(args[0] if args else None, "controller")
        if code == FuncId.CONTROLLER_GETROBOT:
            _arity(args, 3)
            self._handle(args[0], "controller")
            if args[1] != ROBOT_NAME:
                raise _Refusal(E_CAO_OBJECT_NOTFOUND)
            return self._new_handle("robot", args[1])
        if code == FuncId.CONTROLLER_GETVARIABLE:
            _arity(args, 3)
            self._handle(args[0], "controller")
            with self._lock:
                if args[1] not in self.variables:
                    raise _Refusal(E_CAO_OBJECT_NOTFOUND)
            return self._new_handle("variable", args[1])
        if code == FuncId.CONTROLLER_GETROBOTNAMES:
            _arity(args, 2)
            self._handle(args[0], "controller")
            return [ROBOT_NAME]
        if code == FuncId.CONTROLLER_GETVARIABLENAMES:
            _arity(args, 2)
            self._handle(args[0], "controller")
            with self._lock:
                return sorted(self.variables)  # none: [] goes out as VT_EMPTY
        if code == FuncId.ROBOT_GETVARIABLE:
            _arity(args, 3)
            self._handle(args[0], "robot")
            if not isinstance(args[1], str) or args[1].upper() not in ROBOT_VARIABLES:
                raise _Refusal(E_CAO_OBJECT_NOTFOUND)
            return self._new_handle("robot_variable", args[1].upper())
        if code == FuncId.ROBOT_GETVARIABLENAMES:
            _arity(args, 2)
            self._handle(args[0], "robot")
            return list(ROBOT_VARIABLES)
        if code == FuncId.VARIABLE_GETVALUE:
            kind, name = self._handle(args[0] if args else None, "variable", "robot_variable")
            if kind == "robot_variable":
                return self._robot_variable(name)
            with self._lock:
                return self.variables[name]
        if code == FuncId.VARIABLE_PUTVALUE:
            _arity(args, 2)
            kind, name = self._handle(args[0], "variable", "robot_variable")
            if kind == "robot_variable":
                if name not in _WRITABLE_ROBOT_VARIABLES:
                    raise _Refusal(E_CAO_NOT_WRITABLE)
                with self._lock:
                    self.motor_on = bool(args[1])
                return _VOID
            with self._lock:
                self.variables[name] = as_variant(args[1])
            return _VOID
        if code == FuncId.VARIABLE_RELEASE:
            return self._release(args[0] if args else None, "variable", "robot_variable")
        if code == FuncId.ROBOT_RELEASE:
            return self._release(args[0] if args else None, "robot")
        if code == FuncId.ROBOT_HALT:
            self._handle(args[0] if args else None, "robot")
            with self._lock:
                self.halts += 1
                self.events.append(Event("halt", time.monotonic()))
                self._halt_signal.set()
            return _VOID
        if code == FuncId.ROBOT_MOVE:
            _arity(args, 4)
            self._handle(args[0], "robot")
            if args[1] not in MOVE_COMPS or not isinstance(args[3], str | None):
                raise _Refusal(E_INVALIDARG)
            kind, values = _parse_pose(args[2])
            self._require_ready()
            if self._run_move():
                self._set_pose(kind, values)
            return _VOID
        if code == FuncId.ROBOT_SPEED:
            _arity(args, 3)
            self._handle(args[0], "robot")
            axis, speed = args[1], args[2]
            if not isinstance(axis, int) or isinstance(axis, bool) or not -1 <= axis <= 8:
                raise _Refusal(E_INVALIDARG)
            if not isinstance(speed, int | float) or not 0 < speed <= 100:
                raise _Refusal(E_INVALIDARG)
            self._require_taken()
            with self._lock:
                if axis == -1:
                    self.internal_speed = float(speed)
                else:
                    self.axis_speeds[axis] = float(speed)
            return _VOID
        if code == FuncId.ROBOT_CHANGE:
            _arity(args, 2)
            self._handle(args[0], "robot")
            match = _TOOL_WORK.match(args[1]) if isinstance(args[1], str) else None
            if match is None or int(match[2]) > 63:
                raise _Refusal(E_INVALIDARG)
            self._require_taken()
            with self._lock:
                if match[1].lower() == "tool":
                    self.tool = int(match[2])
                else:
                    self.work = int(match[2])
            return _VOID
        if code == FuncId.ROBOT_EXECUTE:
            if len(args) == 2:  # no parameter at all: as if VT_EMPTY (DENSO's clients send it)
                args = [*args, None]
            _arity(args, 3)
            self._handle(args[0], "robot")
            return self._execute(args[1], args[2])
        raise _Refusal(E_NOTIMPL)

    def _robot_variable(self, name: str) -> Any:
        with self._lock:
            if name == "@CURRENT_POSITION":
                return [float(p) for p in self.pose]
            if name == "@CURRENT_ANGLE":
                return [float(j) for j in self.joints]
            if name == "@SERVO_ON":
                return self.motor_on
            if name == "@SPEED":
                return Variant(VarType.R4, self.internal_speed)
            return Variant(VarType.R4, self.ext_speed[0] if self.ext_speed else 100.0)

    def _run_move(self) -> bool:
        """Take ``move_duration_s``, or less if a Robot_Halt comes; True if it ran to the end."""
        with self._lock:
            duration = self.move_duration_s
            self._halt_signal.clear()
            self.events.append(Event("move_start", time.monotonic()))
        halted = duration > 0 and self._halt_signal.wait(duration)
        with self._lock:
            self.events.append(Event("move_end", time.monotonic(), halted=halted))
        return not halted

    def _require_taken(self) -> None:
        with self._lock:
            if not self.arm_taken:
                raise _Refusal(E_ARM_NOT_TAKEN)

    def _require_ready(self) -> None:
        self._require_taken()
        with self._lock:
            if not self.motor_on:
                raise _Refusal(E_MOTOR_OFF)

    def _set_pose(self, kind: str, values: list[float]) -> None:
        with self._lock:
            if kind == "P":
                if len(values) not in (6, 7, 8):
                    raise _Refusal(E_INVALIDARG)
                # P(x, y, z, rx, ry, rz, fig); the ROS driver's slave mode pads an eighth 0.
                values = values[:7]
                self.pose[: len(values)] = values
            else:
                if len(values) < len(self.joints):
                    raise _Refusal(E_INVALIDARG)
                self.joints = values[: len(self.joints)]

    def _take_arm(self, param: Any) -> None:
        """TakeArm ``[group, keep]``: either may be left out (0). RC8 provider guide: keep 0
        sets the internal speed to 100 and the current tool and work to 0; keep 1 keeps them."""
        if param is None or param == "":
            values: list[Any] = []
        elif isinstance(param, list):
            values = param
        else:
            values = [param]
        if len(values) > 2 or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in values
        ):
            raise _Refusal(E_INVALIDARG)
        group, keep = (*values, 0, 0)[:2]
        if group not in ARM_GROUPS or keep not in (0, 1):
            raise _Refusal(E_INVALIDARG)
        with self._lock:
            self.arm_taken = True
            self.arm_group = group
            if keep == 0:
                self.internal_speed, self.tool, self.work = 100.0, 0, 0

    def _execute(self, command: str, param: Any) -> Any:
        if command == "TakeArm":
            self._take_arm(param)
            return None
        if command == "GiveArm":
            with self._lock:
                self.arm_taken = False
                self.arm_group = None
                self.slave_mode = 0
            return None
        if command == "Motor":
            state = param[0] if isinstance(param, list) and param else param
            if not isinstance(state, int | float):
                raise _Refusal(E_INVALIDARG)
            with self._lock:
                self.motor_on = bool(state)
            return None
        if command == "ExtSpeed":
            values = param if isinstance(param, list) else [param]
            if not values or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in values
            ):
                raise _Refusal(E_INVALIDARG)
            with self._lock:
                self.ext_speed = [float(v) for v in values]
            return None
        if command == "CurJnt":
            with self._lock:
                return [float(j) for j in self.joints]
        if command == "CurPos":
            with self._lock:
                return [float(p) for p in self.pose]
        if command == "HighCurJntEx":  # the ROS driver's read: [time stamp ms, J1, J2, ...]
            with self._lock:
                return [float(int(time.monotonic() * 1000)), *map(float, self.joints)]
        if command == "slvChangeMode":
            if not isinstance(param, int) or isinstance(param, bool):
                raise _Refusal(E_INVALIDARG)
            if param != 0:
                self._require_ready()
            with self._lock:
                self.slave_mode = param
                self._slave_epoch = time.monotonic()
            return None
        if command == "slvMove":
            with self._lock:
                mode = self.slave_mode
            if mode == 0:
                raise _Refusal(E_SLVMODE_OFF)
            self._require_ready()
            # The ROS driver sends [pose, mini I/O, hand I/O, ...] when it sends I/O with it.
            if isinstance(param, list) and param and isinstance(param[0], list):
                param = param[0]
            if not isinstance(param, list) or not all(
                isinstance(v, float | int) and not isinstance(v, bool) for v in param
            ):
                raise _Refusal(E_INVALIDARG)
            kind = "P" if mode & SLAVE_POSE_TYPE_MASK == SLAVE_POSE_P else "J"
            self._set_pose(kind, [float(v) for v in param])
            with self._lock:
                current = list(self.pose if kind == "P" else self.joints)
            if mode & SLAVE_MODE_SYNC:
                return _Paced(self._next_cycle(), current)
            return current
        raise _Refusal(E_INVALID_CMD_NAME)

    def _next_cycle(self) -> float:
        with self._lock:
            elapsed = time.monotonic() - self._slave_epoch
            return self._slave_epoch + (int(elapsed / self.cycle_s) + 1) * self.cycle_s


class _Paced:
    """A reply held until the controller's next cycle."""

    def __init__(self, at: float, value: Any):
        self.at, self.value = at, value

    def wait(self) -> Any:
        remaining = self.at - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        return self.value


_VOID = object()  # the call returns nothing: a reply with no arguments


def _arity(args: list[Any], n: int) -> None:
    if len(args) != n:
        raise _Refusal(E_INVALIDARG)


def _numbers(values: Any) -> list[float]:
    if not isinstance(values, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in values
    ):
        raise _Refusal(E_INVALIDARG)
    return [float(v) for v in values]


def _parse_pose(pose: Any) -> tuple[str, list[float]]:
    """A Robot_Move pose, in the forms DENSO's software sends:

    - text: ``"@E P(1, 2, ...)"``, ``"J(0, 0, 90, 0, 90, 0)"`` (pass ``@P``, ``@E``, ``@n``
      or none);
    - ``[values, "P" | "J", "@E"]``: DENSO's Python samples (the pass may be left out);
    - ``[R4/R8 values, I4 type, I4 pass]`` and an optional fourth element (extra joints):
      the ROS driver's PoseData (type P 0, T 1, J 2, V 3; pass @P -1, @E -2, @n n).

    Only P and J poses move the fake (it has no kinematics); T and V are refused.
    """
    kind: str | None = None
    values: list[float] = []
    if isinstance(pose, str):
        match = _POSE_TEXT.match(pose)
        if match is None:
            raise _Refusal(E_INVALIDARG)
        try:
            kind, values = match[1].upper(), [float(v) for v in match[2].split(",")]
        except ValueError:
            raise _Refusal(E_INVALIDARG) from None
    elif isinstance(pose, list) and 2 <= len(pose) <= 4:
        values = _numbers(pose[0])
        type_, pass_ = pose[1], pose[2] if len(pose) > 2 else None
        if isinstance(type_, str) and len(pose) <= 3:
            kind = type_.upper()
            if pass_ is not None and not (isinstance(pass_, str) and _PASS_TEXT.match(pass_)):
                raise _Refusal(E_INVALIDARG)
        elif isinstance(type_, int) and not isinstance(type_, bool) and len(pose) >= 3:
            kind = POSE_TYPES.get(type_)
            if not isinstance(pass_, int) or isinstance(pass_, bool) or pass_ < -2:
                raise _Refusal(E_INVALIDARG)
    if kind not in ("P", "J"):
        raise _Refusal(E_INVALIDARG)
    return kind, values


def _no_delay(conn: socket.socket) -> None:
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
