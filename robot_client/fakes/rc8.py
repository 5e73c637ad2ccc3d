"""A fake DENSO RC8 controller that speaks b-CAP on a loopback TCP socket, for the tests.

It runs in a thread, answers the calls the DENSO drivers make with the same bytes a
controller sends, and behaves like one where it matters to a driver: it keeps handles,
refuses a move (Robot_Move, slvChangeMode, slvMove) with a negative HRESULT unless the arm
is taken (TakeArm) and the motor is on, refuses slvMove outside slave mode, and in the
synchronous slave mode (mode 2) answers each slvMove at its next 8 ms cycle. It keeps the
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

import contextlib
import re
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from robot_client.drivers.bcap import (
    E_ACCESSDENIED,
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

PROVIDER = "CaoProv.DENSO.VRC"
ROBOT_NAME = "Arm"
# What the fake answers when a motion is asked of an arm that was not taken with TakeArm.
E_ARM_NOT_TAKEN = E_ACCESSDENIED

SLAVE_POSE_TYPE_MASK = 0x000F
SLAVE_POSE_P = 0x0001
SLAVE_POSE_J = 0x0002
SLAVE_MODE_SYNC = 0x0200  # mode 2 answers each slvMove at the controller's cycle

_POSE_TEXT = re.compile(r"^\s*(?:@\w+\s+)?([PJ])\s*\(([^)]*)\)\s*$", re.IGNORECASE)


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
    """The fake controller; use as a context manager, or ``start()`` and ``stop()``."""

    def __init__(
        self,
        joints: tuple[float, ...] = (0.0, 0.0, 90.0, 0.0, 90.0, 0.0),
        pose: tuple[float, ...] = (350.0, 0.0, 450.0, 180.0, 0.0, 180.0, 5.0),
        variables: dict[str, Any] | None = None,
        cycle_s: float = 0.008,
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
        self.motor_on = False
        self.slave_mode = 0
        self.ext_speed: list[float] | None = None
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
        self._server: socket.socket | None = None
        self._connections: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._running = threading.Event()

    # lifecycle
    @property
    def host(self) -> str:
        return "127.0.0.1"

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("the fake RC8 is not started")
        return self._server.getsockname()[1]

    def start(self) -> FakeRC8:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((self.host, 0))
        server.listen()
        server.settimeout(0.05)
        self._server = server
        self._running.set()
        self._spawn(self._accept_loop)
        return self

    def stop(self) -> None:
        self._running.clear()
        with self._lock:
            for conn in self._connections:
                _close(conn)
            self._connections.clear()
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self._server is not None:
            self._server.close()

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
    def _spawn(self, target: Any, *args: Any) -> None:
        thread = threading.Thread(target=target, args=args, daemon=True, name="fake-rc8")
        self._threads.append(thread)
        thread.start()

    def _accept_loop(self) -> None:
        assert self._server is not None
        while self._running.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._connections.append(conn)
            self._spawn(self._serve, conn)

    def _serve(self, conn: socket.socket) -> None:
        stream = PacketStream(conn)
        try:
            while self._running.is_set():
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
        finally:
            with self._lock:
                if conn in self._connections:
                    self._connections.remove(conn)
            _close(conn)

    def _answer(self, request: Packet) -> Packet:
        received = time.monotonic()
        args = [a.to_python() for a in request.args]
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

    def _handle(self, value: Any, kind: str) -> str:
        with self._lock:
            entry = self._handles.get(value) if isinstance(value, int) else None
        if entry is None or entry[0] != kind:
            raise _Refusal(E_HANDLE)
        return entry[1]

    def _new_handle(self, kind: str, name: str) -> Variant:
        with self._lock:
            handle = self._next_handle
            self._next_handle += 1
            self._handles[handle] = (kind, name)
        return Variant(VarType.UI4, handle)

    def _release(self, value: Any, kind: str) -> object:
        self._handle(value, kind)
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
        if code == FuncId.VARIABLE_GETVALUE:
            name = self._handle(args[0] if args else None, "variable")
            with self._lock:
                return self.variables[name]
        if code == FuncId.VARIABLE_PUTVALUE:
            _arity(args, 2)
            name = self._handle(args[0], "variable")
            with self._lock:
                self.variables[name] = as_variant(args[1])
            return _VOID
        if code == FuncId.VARIABLE_RELEASE:
            return self._release(args[0] if args else None, "variable")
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
            self._require_ready()
            kind, values = _parse_pose(args[2])
            if self._run_move():
                self._set_pose(kind, values)
            return _VOID
        if code == FuncId.ROBOT_EXECUTE:
            _arity(args, 3)
            self._handle(args[0], "robot")
            return self._execute(args[1], args[2])
        raise _Refusal(E_NOTIMPL)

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

    def _require_ready(self) -> None:
        with self._lock:
            if not self.arm_taken:
                raise _Refusal(E_ARM_NOT_TAKEN)
            if not self.motor_on:
                raise _Refusal(E_MOTOR_OFF)

    def _set_pose(self, kind: str, values: list[float]) -> None:
        with self._lock:
            if kind == "P":
                if len(values) not in (6, 7):
                    raise _Refusal(E_INVALIDARG)
                self.pose[: len(values)] = values
            else:
                if len(values) < len(self.joints):
                    raise _Refusal(E_INVALIDARG)
                self.joints = values[: len(self.joints)]

    def _execute(self, command: str, param: Any) -> Any:
        if command == "TakeArm":
            with self._lock:
                self.arm_taken = True
            return None
        if command == "GiveArm":
            with self._lock:
                self.arm_taken = False
                self.slave_mode = 0
            return None
        if command == "Motor":
            state = param[0] if isinstance(param, list) else param
            with self._lock:
                self.motor_on = bool(state)
            return None
        if command == "ExtSpeed":
            values = param if isinstance(param, list) else [param]
            with self._lock:
                self.ext_speed = [float(v) for v in values]
            return None
        if command == "CurJnt":
            with self._lock:
                return [float(j) for j in self.joints]
        if command == "CurPos":
            with self._lock:
                return [float(p) for p in self.pose]
        if command == "slvChangeMode":
            if not isinstance(param, int):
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
            if not isinstance(param, list) or not all(isinstance(v, float | int) for v in param):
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


def _parse_pose(pose: Any) -> tuple[str, list[float]]:
    """A Robot_Move pose: ``[values, "P"|"J", "@E"]`` or text such as ``"@E P(1, 2, ...)"``."""
    if isinstance(pose, list) and len(pose) >= 2 and isinstance(pose[1], str):
        values, kind = pose[0], pose[1].upper()
        if kind in ("P", "J") and isinstance(values, list):
            try:
                return kind, [float(v) for v in values]
            except (TypeError, ValueError):
                pass
    if isinstance(pose, str):
        match = _POSE_TEXT.match(pose)
        if match:
            try:
                return match[1].upper(), [float(v) for v in match[2].split(",")]
            except ValueError:
                pass
    raise _Refusal(E_INVALIDARG)


def _close(conn: socket.socket) -> None:
    with contextlib.suppress(OSError):
        conn.shutdown(socket.SHUT_RDWR)
    conn.close()
