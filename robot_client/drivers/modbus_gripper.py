"""An electric gripper driven over Modbus (TCP, or RTU on a serial line or a TCP gateway).

Where a gripper keeps its registers, which function codes reach them, which bits mean
what and how its counts scale is a register map (``robot_client.drivers.gripper_maps``):
data, one small typed config per model, chosen by name (``map = "robotiq-2f-85"``) or
written out in the cell file. The driver speaks any map through pymodbus' synchronous
client: the word layout of simple grippers (a command word, a target, a force, a position
and a status word of single bits) and the packed layout of the Robotiq 2F-85/140 (an
activation step, two packed bytes per register, a 2-bit object status, position 0 open and
255 closed). A Grasp&Fling step needs to know whether each gripper really holds the garment
(a grasp failure, Sec. VI-A): the holding bit, or the object status "stopped on contact
while closing".

Every write is checked as Modbus defines the reply: FC06 answers with an echo of the
request, FC16 with the address and count written; a reply that is not is an error, not a
success. The paper's own gripper (Taiyo EGS2-LS-4230, Sec. V-A) publishes no map: see
``gripper_maps.TAIYO_EGS2_LS_4230`` for what to use instead.
"""

from __future__ import annotations

import importlib.util
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ModbusException
from pymodbus.framer import FramerType
from pymodbus.pdu import ModbusPDU

from robot_client.drivers.gripper_maps import (
    GripperMap,
    GripperMapError,
    GripperRegisterMap,
    GripperStatusBits,
    PackedMap,
    WordMap,
    bytes_to_registers,
    registers_to_bytes,
    resolve_map,
)

__all__ = [
    "GripperConnectionError",
    "GripperError",
    "GripperFaultError",
    "GripperMapError",
    "GripperModbusError",
    "GripperRegisterMap",
    "GripperStatus",
    "GripperStatusBits",
    "GripperTimeoutError",
    "ModbusGripper",
    "ModbusGripperConfig",
    "PackedMap",
    "WordMap",
]

log = logging.getLogger(__name__)
_T = TypeVar("_T", bound=ModbusPDU)


class GripperError(RuntimeError):
    """Base of every error this driver raises."""


class GripperConnectionError(GripperError):
    """The gripper cannot be reached, or the connection dropped or went silent."""


class GripperModbusError(GripperError):
    """The gripper answered with a Modbus exception response, or a malformed reply."""

    def __init__(self, message: str, exception_code: int) -> None:
        super().__init__(message)
        self.exception_code = exception_code


class GripperFaultError(GripperError):
    """The gripper reports a fault (its fault bit, or a fault code of its map)."""

    def __init__(self, message: str, code: int = 0) -> None:
        super().__init__(message)
        self.code = code


class GripperTimeoutError(GripperError):
    """A motion (or the activation) did not finish within the configured time."""


class ModbusGripperConfig(BaseModel):
    """One Modbus gripper: where it is, which map it speaks, and how hard to grip."""

    model_config = ConfigDict(extra="forbid")

    name: str = "gripper"
    map: str | GripperMap = Field(
        "generic", description="A map's name (generic, robotiq-2f-85, robotiq-2f-140) or a map"
    )
    transport: Literal["tcp", "rtu", "rtu_over_tcp"] = Field(
        "tcp", description="Modbus TCP, RTU on a serial port, or RTU through a TCP serial gateway"
    )
    host: str = Field("", description="Address for tcp and rtu_over_tcp")
    port: int = Field(502, ge=1, le=65535)
    serial_port: str | None = Field(None, description="rtu: the serial device (/dev/ttyUSB0)")
    baudrate: int = Field(115200, gt=0, description="rtu: the Robotiq default, 115200 8N1")
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    device_id: int | None = Field(
        None, ge=0, le=247, description="Modbus unit id; None: the map's (Robotiq 9, generic 1)"
    )
    open_width_m: float | None = Field(None, ge=0, description="None: the map's full opening")
    close_width_m: float = Field(0.0, ge=0, description="Opening commanded by grip()")
    grip_force_n: float = Field(20.0, gt=0, description="words maps: the force register, in N")
    speed: int = Field(255, ge=0, le=255, description="packed maps: rSP, 0..255")
    force: int = Field(255, ge=0, le=255, description="packed maps: rFR, 0..255")
    activate_on_connect: bool = Field(
        True, description="packed maps: activate at connect unless already active"
    )
    request_timeout_s: float = Field(0.5, gt=0, description="Per Modbus request")
    motion_timeout_s: float = Field(3.0, gt=0, description="open()/close() give up after this")
    activation_timeout_s: float = Field(10.0, gt=0, description="activate() gives up after this")
    poll_interval_s: float = Field(0.01, gt=0)
    position_tolerance_m: float = Field(
        5e-4, gt=0, description="An opening this close to the target counts as reached"
    )

    @field_validator("map")
    @classmethod
    def _known_map(cls, value: str | WordMap | PackedMap) -> str | WordMap | PackedMap:
        resolve_map(value)  # a GripperMapError is a ValueError: the config names the field
        return value

    @model_validator(mode="after")
    def _fits_registers(self) -> ModbusGripperConfig:
        if self.transport == "rtu" and not self.serial_port:
            raise ValueError('transport "rtu" needs serial_port (or use "rtu_over_tcp" with host)')
        if self.transport != "rtu" and not self.host:
            raise ValueError(f'transport "{self.transport}" needs host')
        gripper_map = self.resolved_map
        if isinstance(gripper_map, WordMap):
            for label, value in (
                ("open_width_m", self.open_width * gripper_map.position_counts_per_m),
                ("close_width_m", self.close_width_m * gripper_map.position_counts_per_m),
                ("grip_force_n", self.grip_force_n * gripper_map.force_counts_per_n),
            ):
                if round(value) > 0xFFFF:
                    raise ValueError(
                        f"{label} is {round(value)} counts, more than a register holds"
                    )
        elif self.open_width > gripper_map.stroke_m or self.close_width_m > gripper_map.stroke_m:
            raise ValueError(
                f"{gripper_map.model} opens {gripper_map.stroke_m * 1000:g} mm at most"
            )
        return self

    @property
    def resolved_map(self) -> WordMap | PackedMap:
        return resolve_map(self.map)

    @property
    def unit_id(self) -> int:
        return self.resolved_map.default_unit_id if self.device_id is None else self.device_id

    @property
    def open_width(self) -> float:
        if self.open_width_m is not None:
            return self.open_width_m
        gripper_map = self.resolved_map
        return (
            gripper_map.open_width_m if isinstance(gripper_map, WordMap) else gripper_map.stroke_m
        )


@dataclass(frozen=True)
class GripperStatus:
    width_m: float
    done: bool
    holding: bool
    fault: bool
    activated: bool = True  # word maps have no activation step
    activation_status: int | None = None  # packed maps: gSTA
    object_status: int | None = None  # packed maps: gOBJ
    going: bool | None = None  # packed maps: gGTO, the echo of the go request
    fault_code: int = 0  # packed maps: gFLT
    position_count: int | None = None
    requested_count: int | None = None  # packed maps: gPR, the echo of the request


class ModbusGripper:
    """A Modbus gripper; implements ``Gripper``.

    The connection is opened on first use or by :meth:`connect` (which also activates a
    gripper whose map has an activation step) and closed by :meth:`close`; :meth:`grip`
    closes the fingers and :meth:`release` opens them.
    """

    def __init__(self, config: ModbusGripperConfig) -> None:
        self.config = config
        self.name = config.name
        self.map = config.resolved_map
        self._last_warning = 0
        self._unavailable = ""
        self._client = self._make_client()

    def _make_client(self) -> ModbusTcpClient | ModbusSerialClient:
        config, timeout = self.config, self.config.request_timeout_s
        # Reconnection is the driver's decision, made on the next call: no retries, no delay.
        if config.transport != "rtu":
            framer = FramerType.SOCKET if config.transport == "tcp" else FramerType.RTU
            return ModbusTcpClient(
                config.host,
                port=config.port,
                framer=framer,
                timeout=timeout,
                retries=0,
                reconnect_delay=0,
            )
        if importlib.util.find_spec("serial") is None:
            # said at connect(), so that a cell file builds on a PC without it
            self._unavailable = (
                f"{self.name}: Modbus RTU on {config.serial_port} needs pyserial "
                "(pip install pyserial), or a TCP serial gateway (transport rtu_over_tcp)"
            )
            return ModbusTcpClient("localhost", port=config.port, retries=0, reconnect_delay=0)
        import serial  # noqa: F401  pymodbus' serial client looks for it in sys.modules

        return ModbusSerialClient(
            config.serial_port or "",
            framer=FramerType.RTU,
            baudrate=config.baudrate,
            bytesize=8,
            parity=config.parity,
            stopbits=config.stopbits,
            timeout=timeout,
            retries=0,
            reconnect_delay=0,
        )

    def connect(self) -> None:
        if self._unavailable:
            raise GripperConnectionError(self._unavailable)
        if not self._client.connect():
            raise GripperConnectionError(
                f"{self.name}: cannot connect to Modbus gripper at {self._where()}"
            )
        if isinstance(self.map, PackedMap) and self.config.activate_on_connect:
            # An active gripper is left as it is: activating moves the fingers end to end.
            status = self.status(check=False)
            code = status.fault_code
            if not status.activated or (code and self._fault_class(code) == "major"):
                self.activate()

    @property
    def is_connected(self) -> bool:
        return bool(self._client.connected)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> ModbusGripper:
        self.connect()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- Gripper ---------------------------------------------------------------------

    def release(self) -> None:
        """Open to the opening width and wait until the motion is done."""
        self._move(self.config.open_width)

    def grip(self) -> bool:
        """Close to ``close_width_m``; True if the fingers stopped on an object."""
        return self._move(self.config.close_width_m).holding

    def is_holding(self) -> bool:
        return self.status().holding

    # -- packed maps -------------------------------------------------------------------

    def activate(self) -> GripperStatus:
        """Reset (rACT 0), activate (rACT 1) and wait for the activation to complete
        (gSTA 3), as the Robotiq manual's first steps do; this also clears a major fault.
        A word map has no activation: its status is returned."""
        if not isinstance(self.map, PackedMap):
            return self.status()
        m = self.map
        self._write_request(self._request_block(activate=0, go=0, position=0))
        self._write_request(self._request_block(activate=1, go=0, position=0))
        deadline = time.monotonic() + self.config.activation_timeout_s
        while True:
            status = self.status(check=False)
            if status.fault_code and self._fault_class(status.fault_code) in ("major", "minor"):
                self._raise_fault(status.fault_code, "during activation")
            if status.activated:
                log.info("%s: activated (%s at %s)", self.name, m.model, self._where())
                return status
            if time.monotonic() > deadline:
                raise GripperTimeoutError(
                    f"{self.name}: activation did not complete within "
                    f"{self.config.activation_timeout_s:g} s (gSTA {status.activation_status}); "
                    "check the gripper's power and that nothing blocks the fingers"
                )
            time.sleep(self.config.poll_interval_s)

    # -- diagnostics -----------------------------------------------------------------

    def status(self, *, check: bool = True) -> GripperStatus:
        """Read the gripper's state; raises on a fault (unless ``check`` is False)."""
        if isinstance(self.map, PackedMap):
            status = self._packed_status()
            if check:
                self._check_packed(status)
            return status
        return self._word_status(check)

    # -- internals -------------------------------------------------------------------

    def _where(self) -> str:
        if self.config.transport == "rtu":
            return f"{self.config.serial_port} (unit {self.config.unit_id})"
        return f"{self.config.host}:{self.config.port} (unit {self.config.unit_id})"

    def _fault_class(self, code: int) -> str:
        assert isinstance(self.map, PackedMap)
        entry = self.map.fault_codes.get(code)
        return entry.fault_class if entry is not None else "major"

    def _raise_fault(self, code: int, when: str = "") -> None:
        assert isinstance(self.map, PackedMap)
        entry = self.map.fault_codes.get(code)
        text = entry.text if entry else "a fault code the map does not list"
        kind = entry.fault_class if entry else "unknown"
        advice = {
            "major": "; activate() again (a reset) once the cause is gone",
            "minor": "; it clears when its cause does",
            "priority": "; the request came before the activation completed",
        }.get(kind, "")
        where = f" {when}" if when else ""
        raise GripperFaultError(
            f"{self.name}: {self.map.model} at {self._where()} reports fault 0x{code:02X}"
            f"{where} ({kind}: {text}){advice}",
            code,
        )

    def _check_packed(self, status: GripperStatus) -> None:
        code = status.fault_code
        if code and self._fault_class(code) == "warning":
            if code != self._last_warning:
                assert isinstance(self.map, PackedMap)
                log.warning(
                    "%s: fault 0x%02X (%s), a warning: going on",
                    self.name, code, self.map.fault_codes[code].text,
                )  # fmt: skip
            self._last_warning = code
            return
        self._last_warning = 0
        if code:
            self._raise_fault(code)
        if not status.activated:
            raise GripperFaultError(
                f"{self.name}: {self.map.model} at {self._where()} is not activated; "
                "activate() it (connect() does, with activate_on_connect)"
            )

    def _request_block(self, *, activate: int, go: int, position: int) -> list[int]:
        """The request registers; a reset or an activation carries zeros besides rACT, as
        the Robotiq manual's activation example does."""
        m = self.map
        assert isinstance(m, PackedMap)
        block = bytearray(m.request.size)
        m.activate.put(block, activate)
        m.go.put(block, go)
        m.position_request.put(block, position)
        if go and m.speed_request is not None:
            m.speed_request.put(block, self.config.speed)
        if go and m.force_request is not None:
            m.force_request.put(block, self.config.force)
        return bytes_to_registers(block)

    def _write_request(self, registers: list[int]) -> None:
        m = self.map
        assert isinstance(m, PackedMap)
        if m.request.function == 16:
            self._write_many(m.request.address, registers)
        else:
            for offset, value in enumerate(registers):
                self._write_one(m.request.address + offset, value)

    def _packed_status(self) -> GripperStatus:
        m = self.map
        assert isinstance(m, PackedMap)
        block = registers_to_bytes(
            self._read(m.status.address, m.status.registers, m.status.function)
        )
        obj = m.object_status.get(block)
        going = m.go_echo.get(block) if m.go_echo is not None else None
        position = m.position.get(block)
        activated = bool(m.activated.get(block)) and (
            m.activation_status.get(block) == m.activation_complete
        )
        return GripperStatus(
            width_m=m.width_for_count(position),
            # gOBJ "in motion" is only meaningful while gGTO is 1 (manual 4.4)
            done=obj != m.object_moving or going == 0,
            holding=obj == m.object_contact_closing,
            fault=m.fault.get(block) != 0,
            activated=activated,
            activation_status=m.activation_status.get(block),
            object_status=obj,
            going=None if going is None else bool(going),
            fault_code=m.fault.get(block),
            position_count=position,
            requested_count=m.position_echo.get(block) if m.position_echo else None,
        )

    def _word_status(self, check: bool) -> GripperStatus:
        m = self.map
        assert isinstance(m, WordMap)
        regs, bits = m.registers, m.status_bits
        position = self._read(regs.position, 1, m.read_function)[0]
        word = self._read(regs.status, 1, m.read_function)[0]
        status = GripperStatus(
            width_m=position / m.position_counts_per_m,
            done=bool(word >> bits.done & 1),
            holding=bool(word >> bits.holding & 1),
            fault=bool(word >> bits.fault & 1),
        )
        if check and status.fault:
            raise GripperFaultError(
                f"{self.name}: gripper at {self._where()} reports a fault "
                f"(status word 0x{word:04X}); clear it on the gripper before going on"
            )
        return status

    def _move(self, width_m: float) -> GripperStatus:
        if isinstance(self.map, PackedMap):
            return self._move_packed(width_m)
        return self._move_words(width_m)

    def _move_packed(self, width_m: float) -> GripperStatus:
        m = self.map
        assert isinstance(m, PackedMap)
        cfg = self.config
        target = m.count_for_width(width_m)
        self._write_request(self._request_block(activate=1, go=1, position=target))
        deadline = time.monotonic() + cfg.motion_timeout_s
        while True:
            status = self.status()
            # The status describes this request once gPR echoes it ("the position request
            # echo tells that the command was well received and the status is valid").
            taken = status.requested_count in (None, target) and status.going is not False
            if taken and status.done:
                return status
            if time.monotonic() > deadline:
                raise GripperTimeoutError(
                    f"{self.name}: move to {width_m * 1000:.1f} mm (count {target}) did not "
                    f"finish within {cfg.motion_timeout_s:g} s (count {status.position_count}, "
                    f"gOBJ {status.object_status})"
                )
            time.sleep(cfg.poll_interval_s)

    def _move_words(self, width_m: float) -> GripperStatus:
        m = self.map
        assert isinstance(m, WordMap)
        cfg, regs = self.config, m.registers
        self._write_word(regs.position_target, round(width_m * m.position_counts_per_m))
        self._write_word(regs.force, round(cfg.grip_force_n * m.force_counts_per_n))
        self._write_word(regs.command, m.move_command)
        deadline = time.monotonic() + cfg.motion_timeout_s
        # The done bit of the previous motion can still be set for a cycle after the
        # command is written, so done alone proves nothing until it was seen cleared,
        # unless the fingers already are where this move ends (a repeated open or close).
        closing = width_m < cfg.open_width
        seen_busy = False
        while True:
            status = self.status()
            seen_busy = seen_busy or not status.done
            at_target = abs(status.width_m - width_m) <= cfg.position_tolerance_m
            if status.done and (seen_busy or at_target or (closing and status.holding)):
                return status
            if time.monotonic() > deadline:
                raise GripperTimeoutError(
                    f"{self.name}: move to {width_m * 1000:.1f} mm did not finish within "
                    f"{cfg.motion_timeout_s:g} s (opening {status.width_m * 1000:.1f} mm)"
                )
            time.sleep(cfg.poll_interval_s)

    def _write_word(self, address: int, value: int) -> None:
        assert isinstance(self.map, WordMap)
        if self.map.write_function == 16:
            self._write_many(address, [value])
        else:
            self._write_one(address, value)

    def _read(self, address: int, count: int, function: int) -> list[int]:
        if function == 4:
            read = self._client.read_input_registers
        else:
            read = self._client.read_holding_registers
        response = self._request(
            f"reading {count} register{'s' if count > 1 else ''} at {address} (FC{function:02d})"
            if count > 1
            else f"reading register {address}",
            lambda: read(address, count=count, device_id=self.config.unit_id),
        )
        if len(response.registers) < count:
            raise GripperModbusError(
                f"{self.name}: {self._where()} answered {len(response.registers)} registers "
                f"for {count} at {address}",
                0,
            )
        return list(response.registers[:count])

    def _write_one(self, address: int, value: int) -> None:
        response = self._request(
            f"writing {value} to register {address}",
            lambda: self._client.write_register(address, value, device_id=self.config.unit_id),
        )
        # Modbus application protocol 6.6: "the normal response is an echo of the request"
        echoed = (response.address, list(response.registers[:1]))
        if echoed != (address, [value]):
            raise GripperModbusError(
                f"{self.name}: {self._where()} answered writing {value} to register {address} "
                f"with register {echoed[0]} = {echoed[1]}: not the echo Modbus defines",
                0,
            )

    def _write_many(self, address: int, values: list[int]) -> None:
        response = self._request(
            f"writing {len(values)} registers at {address} (FC16)",
            lambda: self._client.write_registers(address, values, device_id=self.config.unit_id),
        )
        if (response.address, response.count) != (address, len(values)):
            raise GripperModbusError(
                f"{self.name}: {self._where()} answered writing {len(values)} registers at "
                f"{address} with {response.count} at {response.address}",
                0,
            )

    def _request(self, what: str, call: Callable[[], _T]) -> _T:
        if self._unavailable:
            raise GripperConnectionError(self._unavailable)
        try:
            response = call()
        except ModbusException as exc:
            # Drop the socket so that the next call starts from a fresh connection.
            self._client.close()
            raise GripperConnectionError(
                f"{self.name}: {what} at {self._where()} failed: {exc}"
            ) from exc
        if response.isError():
            code = getattr(response, "exception_code", 0)
            try:
                label = ExcCodes(code).name
            except ValueError:
                label = "not a standard code"
            raise GripperModbusError(
                f"{self.name}: gripper at {self._where()} refused {what}: "
                f"Modbus exception {code} ({label})",
                code,
            )
        return response
