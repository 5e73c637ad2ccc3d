"""A fake electric gripper that speaks Modbus on a loopback TCP socket, for dry runs.

It speaks any register map of ``robot_client.drivers.gripper_maps``: the generic word map
(command, position target, force, position, status; a move command sends the fingers
toward the target) and the Robotiq 2F-85/140's packed map (reset and activation through
rACT and gSTA, motion through rGTO and rPR, the 2-bit object status gOBJ, the fault code
gFLT, position 0 open and 255 closed). Closing on an object ``object_width_m`` wide stops
there and reports holding, as a real gripper closing on a garment does.

The Modbus side is written here, not borrowed, so that it behaves as the Modbus application
protocol says a device does: framing as Modbus TCP (MBAP header) or as RTU frames (unit,
PDU, CRC-16) over the TCP stream, as a serial-to-Ethernet gateway carries them; FC03,
FC04, FC06 and FC16, with exception responses 01 (function), 02 (address) and 03 (value);
an FC06 reply that echoes the request; no answer at all to a frame for another unit id or
with a bad CRC, as a device on an RS-485 line stays silent (a broadcast, unit 0, is
carried out and not answered). Every frame it receives is kept in ``frames``.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from typing import Literal

from robot_client.drivers.gripper_maps import (
    PackedMap,
    WordMap,
    bytes_to_registers,
    registers_to_bytes,
    resolve_map,
)
from robot_client.fakes.tcp import LoopbackServer

ILLEGAL_FUNCTION, ILLEGAL_ADDRESS, ILLEGAL_VALUE = 0x01, 0x02, 0x03


def crc16(data: bytes) -> int:
    """CRC-16/MODBUS of an RTU frame (polynomial 0xA001 reflected, initial 0xFFFF)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def rtu_frame(unit: int, pdu: bytes) -> bytes:
    """An RTU frame: unit, PDU and the CRC, low byte first."""
    body = bytes([unit]) + pdu
    return body + struct.pack("<H", crc16(body))


def move_fingers(
    position: float, target: float, step: float, object_count: float | None
) -> tuple[float, bool, bool]:
    """One step of the word layout's fingers, in position counts: (position, moving, holding).

    The fingers go toward ``target`` by at most ``step``; closing (toward fewer counts) on
    an object at ``object_count`` short of the target, they stop there and hold.
    """
    stop_at = target
    closing = target < position
    if closing and object_count is not None:
        stop_at = max(target, object_count)
    if abs(stop_at - position) <= step:
        return stop_at, False, closing and stop_at > target
    return position + (step if stop_at > position else -step), True, False


class _WordGripper:
    """The word layout: a move command starts a motion; status bits done, holding, fault."""

    def __init__(self, m: WordMap, object_width_m, speed_m_s, open_width_m) -> None:
        self.map = m
        self.registers = dict.fromkeys(m.registers.addresses, 0)
        self.object_width_m = object_width_m
        self.speed_counts_s = speed_m_s * m.position_counts_per_m
        self.fault = False
        self.moves = 0
        self.forces: list[int] = []
        self._position = (open_width_m if open_width_m is not None else m.open_width_m) * (
            m.position_counts_per_m
        )
        self._target = self._position
        self._moving = False
        self._holding = False
        self._last = time.monotonic()

    def readable(self, function: int, address: int, count: int) -> bool:
        return all(a in self.registers for a in range(address, address + count))

    def writable(self, address: int, count: int) -> bool:
        return self.readable(3, address, count)

    def read(self, address: int, count: int) -> list[int]:
        self.advance()
        return [self.registers[a] for a in range(address, address + count)]

    def write(self, address: int, values: list[int]) -> None:
        self.advance()
        for offset, value in enumerate(values):
            self.registers[address + offset] = value
        regs = self.map.registers
        if self.registers[regs.command] == self.map.move_command:
            self.registers[regs.command] = 0
            self._target = float(self.registers[regs.position_target])
            self.forces.append(self.registers[regs.force])
            self.moves += 1
            self._moving, self._holding = True, False
        self.advance()

    def advance(self) -> None:
        now = time.monotonic()
        dt, self._last = now - self._last, now
        m = self.map
        if self._moving:
            width = self.object_width_m
            self._position, self._moving, self._holding = move_fingers(
                self._position,
                self._target,
                self.speed_counts_s * dt,
                None if width is None else width * m.position_counts_per_m,
            )
        bits = m.status_bits
        word = (not self._moving) << bits.done
        word |= self._holding << bits.holding
        word |= self.fault << bits.fault
        self.registers[m.registers.status] = word
        self.registers[m.registers.position] = min(round(self._position), 0xFFFF)


class _PackedGripper:
    """The packed layout, as the Robotiq manual describes the gripper's behaviour."""

    def __init__(self, m: PackedMap, object_width_m, speed_m_s, activation_s) -> None:
        self.map = m
        self.request = bytearray(m.request.size)
        self.object_width_m = object_width_m
        self.speed_m_s = speed_m_s
        self.activation_s = activation_s
        self.fault_code = 0  # a test sets it; a reset (rACT 0) clears it
        self.moves = 0
        self.activations = 0
        self.gsta = 0
        self.gact = 0
        self.ggto = 0
        self.gobj = 0
        self.gpr = 0
        self._priority = 0  # a priority fault of the last request
        self._position = float(m.open_count)
        self._target = self._position
        self._moving = False
        self._activation_started = 0.0
        self._last = time.monotonic()

    def readable(self, function: int, address: int, count: int) -> bool:
        m = self.map
        inside = (
            m.status.address <= address and address + count <= m.status.address + m.status.registers
        )
        # the request registers read back what was written (FC03), as on the gripper
        request = (
            m.request.address <= address
            and address + count <= m.request.address + m.request.registers
        )
        return inside or (request and function == 3)

    def writable(self, address: int, count: int) -> bool:
        m = self.map
        return (
            m.request.address <= address
            and address + count <= m.request.address + m.request.registers
        )

    def read(self, address: int, count: int) -> list[int]:
        self.advance()
        m = self.map
        if m.request.address <= address < m.request.address + m.request.registers:
            regs = bytes_to_registers(self.request)
            start = address - m.request.address
            return regs[start : start + count]
        regs = bytes_to_registers(self.status_block())
        start = address - m.status.address
        return regs[start : start + count]

    def write(self, address: int, values: list[int]) -> None:
        self.advance()
        m = self.map
        regs = bytes_to_registers(self.request)
        start = address - m.request.address
        regs[start : start + len(values)] = values
        self.request = registers_to_bytes(regs)
        self._take_request()
        self.advance()

    def _take_request(self) -> None:
        m = self.map
        ract, rgto = m.activate.get(self.request), m.go.get(self.request)
        self._priority = 0
        if not ract:
            # reset: the gripper clears its status and its faults (manual 4.3, rACT)
            self.gact = self.gsta = self.ggto = self.gobj = 0
            self.fault_code = 0
            self._moving = False
            if rgto:
                self._priority = 0x07  # the activation bit must be set prior to action
            return
        self.gact = 1
        if self.gsta == 0:
            self.gsta = 1
            self.activations += 1
            self._activation_started = time.monotonic()
        if not rgto:
            self.ggto = 0
            self._moving = False
            return
        if self.gsta != m.activation_complete:
            self._priority = 0x05  # action delayed, activation must be completed first
            return
        self._go()

    def _go(self) -> None:
        m = self.map
        target = m.position_request.get(self.request)
        self.ggto = 1
        if target == self.gpr and not self._moving and self.gobj != m.object_moving:
            return  # the same request again: nothing to do
        self.gpr = target
        self._target = float(target)
        self._moving = True
        self.gobj = m.object_moving
        self.moves += 1

    def advance(self) -> None:
        now = time.monotonic()
        dt, self._last = now - self._last, now
        m = self.map
        if self.gsta == 1 and now - self._activation_started >= self.activation_s:
            self.gsta = m.activation_complete
            self._position = float(m.open_count)  # activation ends with the fingers open
            if self._priority == 0x05 and m.go.get(self.request):
                self._priority = 0
                self._go()
        if not self._moving:
            return
        span = abs(m.closed_count - m.open_count)
        speed = (
            self.speed_m_s
            * max(m.speed_request.get(self.request) if m.speed_request else 255, 1)
            / 255
        )
        step = speed / m.stroke_m * span * dt
        closing = (self._target - self._position) * (m.closed_count - m.open_count) > 0
        stop_at = self._target
        contact = False
        if closing and self.object_width_m is not None:
            object_count = m.count_for_width(self.object_width_m)
            if (object_count - self._target) * (m.closed_count - m.open_count) < 0:
                stop_at, contact = float(object_count), True
        if abs(stop_at - self._position) <= step:
            self._position = stop_at
            self._moving = False
            self.gobj = m.object_contact_closing if contact else m.object_at_position
        else:
            self._position += step if stop_at > self._position else -step

    def status_block(self) -> bytearray:
        m = self.map
        block = bytearray(m.status.size)
        m.activated.put(block, self.gact)
        m.activation_status.put(block, self.gsta)
        m.object_status.put(block, self.gobj)
        m.fault.put(block, self.fault_code or self._priority)
        if m.position_echo is not None:
            m.position_echo.put(block, self.gpr)
        m.position.put(block, min(max(round(self._position), 0), 255))
        if m.current is not None:
            holding = self.gobj == m.object_contact_closing
            m.current.put(block, 0x10 if self._moving else 0x08 if holding else 0)
        if m.go_echo is not None:
            m.go_echo.put(block, self.ggto)
        return block


class FakeModbusGripper:
    """The gripper and its Modbus server in their own threads; use as a context manager."""

    def __init__(
        self,
        gripper_map: str | WordMap | PackedMap = "generic",
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        unit_id: int | None = None,
        framing: Literal["tcp", "rtu"] = "tcp",
        object_width_m: float | None = 0.004,
        speed_m_s: float = 0.5,
        open_width_m: float | None = None,
        activation_s: float = 0.2,
    ) -> None:
        self.map = resolve_map(gripper_map)
        self.unit_id = self.map.default_unit_id if unit_id is None else unit_id
        self.framing = framing
        self.frames: list[bytes] = []  # every request frame received, as it came
        self._lock = threading.Lock()
        if isinstance(self.map, PackedMap):
            self.device: _WordGripper | _PackedGripper = _PackedGripper(
                self.map, object_width_m, speed_m_s, activation_s
            )
        else:
            self.device = _WordGripper(self.map, object_width_m, speed_m_s, open_width_m)
        self._tcp = LoopbackServer(
            "fake gripper",
            self._serve,
            configure=_read_timeout,
            host=host,
            port=port,
            join_timeout_s=5.0,
        )

    # -- what tests look at and set ---------------------------------------------------

    @property
    def moves(self) -> int:
        return self.device.moves

    @property
    def fault(self) -> bool:
        return bool(
            self.device.fault if isinstance(self.device, _WordGripper) else self.device.fault_code
        )

    @fault.setter
    def fault(self, value: bool) -> None:
        """The word map's fault bit; on a packed map, fault code 0x0E (overcurrent)."""
        with self._lock:
            if isinstance(self.device, _WordGripper):
                self.device.fault = value
            else:
                self.device.fault_code = 0x0E if value else 0

    def set_fault_code(self, code: int) -> None:
        """A packed map's gFLT; a reset (rACT 0) clears it, as on the gripper."""
        assert isinstance(self.device, _PackedGripper)
        with self._lock:
            self.device.fault_code = code

    # -- lifecycle --------------------------------------------------------------------

    def start(self) -> FakeModbusGripper:
        self._tcp.start()
        return self

    @property
    def host(self) -> str:
        return self._tcp.host

    @property
    def port(self) -> int:
        return self._tcp.port

    def stop(self) -> None:
        self._tcp.stop()

    def __enter__(self) -> FakeModbusGripper:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _serve(self, connection: socket.socket) -> None:
        buffer = b""
        with connection:
            while self._tcp.running:
                try:
                    chunk = connection.recv(512)
                except TimeoutError:
                    if buffer and self.framing == "rtu":
                        # a frame this fake cannot size (an unknown function): the line's
                        # silence ends it, as 3.5 character times do on RS-485
                        reply, buffer = self._rtu(buffer), b""
                        if reply:
                            connection.sendall(reply)
                    continue
                except OSError:
                    return
                if not chunk:
                    return
                buffer += chunk
                while True:
                    frame, buffer = self._split(buffer)
                    if frame is None:
                        break
                    reply = self._mbap(frame) if self.framing == "tcp" else self._rtu(frame)
                    if reply:
                        try:
                            connection.sendall(reply)
                        except OSError:
                            return

    # -- framing ---------------------------------------------------------------------

    def _split(self, buffer: bytes) -> tuple[bytes | None, bytes]:
        if self.framing == "tcp":
            if len(buffer) < 7:
                return None, buffer
            length = struct.unpack(">H", buffer[4:6])[0]
            if len(buffer) < 6 + length:
                return None, buffer
            return buffer[: 6 + length], buffer[6 + length :]
        if len(buffer) < 2:
            return None, buffer
        function = buffer[1]
        if function in (3, 4, 6):
            size = 8
        elif function == 16:
            if len(buffer) < 7:
                return None, buffer
            size = 9 + buffer[6]
        else:
            return None, buffer  # sized by the line's silence (see _serve)
        if len(buffer) < size:
            return None, buffer
        return buffer[:size], buffer[size:]

    def _mbap(self, frame: bytes) -> bytes | None:
        self.frames.append(frame)
        transaction, protocol, _length, unit = struct.unpack(">HHHB", frame[:7])
        if protocol != 0:
            return None
        reply = self._answer(unit, frame[7:])
        if reply is None:
            return None
        return struct.pack(">HHHB", transaction, 0, len(reply) + 1, unit) + reply

    def _rtu(self, frame: bytes) -> bytes | None:
        self.frames.append(frame)
        if len(frame) < 4 or crc16(frame[:-2]) != struct.unpack("<H", frame[-2:])[0]:
            return None  # a bad CRC: an RTU device says nothing
        unit = frame[0]
        reply = self._answer(unit, frame[1:-2])
        return None if reply is None else rtu_frame(unit, reply)

    # -- the application protocol ---------------------------------------------------

    def _answer(self, unit: int, pdu: bytes) -> bytes | None:
        """The reply PDU, or None where a device stays silent."""
        broadcast = unit == 0
        if unit != self.unit_id and not broadcast:
            return None
        if not pdu:
            return None
        function = pdu[0]
        with self._lock:
            reply = self._apply(function, pdu)
        return None if broadcast else reply

    def _apply(self, function: int, pdu: bytes) -> bytes:
        def error(code: int) -> bytes:
            return bytes([function | 0x80, code])

        device = self.device
        if function in (3, 4):
            if len(pdu) != 5:
                return error(ILLEGAL_VALUE)
            address, count = struct.unpack(">HH", pdu[1:5])
            if not 1 <= count <= 125:
                return error(ILLEGAL_VALUE)
            if not device.readable(function, address, count):
                return error(ILLEGAL_ADDRESS)
            values = device.read(address, count)
            return bytes([function, 2 * count]) + struct.pack(f">{count}H", *values)
        if function == 6:
            if len(pdu) != 5:
                return error(ILLEGAL_VALUE)
            address, value = struct.unpack(">HH", pdu[1:5])
            if not device.writable(address, 1):
                return error(ILLEGAL_ADDRESS)
            device.write(address, [value])
            return pdu  # Modbus: the normal response is an echo of the request
        if function == 16:
            if len(pdu) < 6:
                return error(ILLEGAL_VALUE)
            address, count, byte_count = struct.unpack(">HHB", pdu[1:6])
            if not 1 <= count <= 123 or byte_count != 2 * count or len(pdu) != 6 + byte_count:
                return error(ILLEGAL_VALUE)
            if not device.writable(address, count):
                return error(ILLEGAL_ADDRESS)
            device.write(address, list(struct.unpack(f">{count}H", pdu[6:])))
            return struct.pack(">BHH", 16, address, count)
        return error(ILLEGAL_FUNCTION)


def _read_timeout(connection: socket.socket) -> None:
    """Reads return every 0.05 s: the serving loop sees a stop, and an RTU frame's end."""
    connection.settimeout(0.05)
