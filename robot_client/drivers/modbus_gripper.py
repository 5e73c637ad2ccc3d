"""An electric gripper driven over Modbus TCP, with a configurable register map.

The cell's grippers (Taiyo EGS2-LS-4230 in the paper, Sec. V-A) and most electric
grippers expose the same few things as holding or input registers: a command word, a
position target, a gripping force, the actual position and a status word whose bits
say "motion done", "holding an object" and "fault". Vendors differ only in the
addresses, the bits and the scaling, so those live in :class:`ModbusGripperConfig`
and the driver speaks plain Modbus function codes 3/4 (read) and 6 (write) through
pymodbus' synchronous client. A Grasp&Fling step needs to know whether each gripper
really holds the garment (a grasp failure, Sec. VI-A), which is the holding bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pymodbus.client import ModbusTcpClient
from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ModbusException

_T = TypeVar("_T")


class GripperError(RuntimeError):
    """Base of every error this driver raises."""


class GripperConnectionError(GripperError):
    """The gripper cannot be reached, or the connection dropped or went silent."""


class GripperModbusError(GripperError):
    """The gripper answered with a Modbus exception response."""

    def __init__(self, message: str, exception_code: int) -> None:
        super().__init__(message)
        self.exception_code = exception_code


class GripperFaultError(GripperError):
    """The gripper's status word has its fault bit set."""


class GripperTimeoutError(GripperError):
    """A motion did not finish within the configured time."""


class GripperRegisterMap(BaseModel):
    """Register addresses, 0-based as on the wire (not the 4xxxx numbering of manuals)."""

    model_config = ConfigDict(extra="forbid")

    command: int = Field(0, ge=0, le=0xFFFF, description="Command word (holding register)")
    position_target: int = Field(1, ge=0, le=0xFFFF, description="Target opening (holding)")
    force: int = Field(2, ge=0, le=0xFFFF, description="Gripping force limit (holding)")
    position: int = Field(3, ge=0, le=0xFFFF, description="Actual opening (feedback)")
    status: int = Field(4, ge=0, le=0xFFFF, description="Status bits (feedback)")
    feedback_table: Literal["holding", "input"] = Field(
        "holding", description="Whether position and status are holding or input registers"
    )

    @model_validator(mode="after")
    def _distinct(self) -> GripperRegisterMap:
        written = {"command": self.command, "position_target": self.position_target}
        written["force"] = self.force
        if len(set(written.values())) != len(written):
            raise ValueError(f"command, position_target and force must differ: {written}")
        if self.feedback_table == "holding" and self.position == self.status:
            raise ValueError("position and status must be different registers")
        return self


class GripperStatusBits(BaseModel):
    """Bit numbers (0 = least significant) in the status word."""

    model_config = ConfigDict(extra="forbid")

    done: int = Field(0, ge=0, le=15, description="The last motion finished")
    holding: int = Field(1, ge=0, le=15, description="The fingers stopped on an object")
    fault: int = Field(2, ge=0, le=15, description="The gripper is in fault")

    @model_validator(mode="after")
    def _distinct(self) -> GripperStatusBits:
        if len({self.done, self.holding, self.fault}) != 3:
            raise ValueError("done, holding and fault must be different bits")
        return self


class ModbusGripperConfig(BaseModel):
    """One Modbus TCP gripper. The default map is a generic layout: set the real one
    from the gripper's manual."""

    model_config = ConfigDict(extra="forbid")

    name: str = "gripper"
    host: str
    port: int = Field(502, ge=1, le=65535)
    device_id: int = Field(1, ge=0, le=255, description="Modbus unit identifier")
    registers: GripperRegisterMap = GripperRegisterMap()
    status_bits: GripperStatusBits = GripperStatusBits()
    move_command: int = Field(1, ge=1, le=0xFFFF, description="Command word that starts a move")
    position_counts_per_m: float = Field(1e4, gt=0, description="Register counts per metre")
    force_counts_per_n: float = Field(1.0, gt=0, description="Register counts per newton")
    open_width_m: float = Field(0.03, ge=0, description="Opening commanded by open()")
    close_width_m: float = Field(0.0, ge=0, description="Opening commanded by close()")
    grip_force_n: float = Field(20.0, gt=0)
    request_timeout_s: float = Field(0.5, gt=0, description="Per Modbus request")
    motion_timeout_s: float = Field(3.0, gt=0, description="open()/close() give up after this")
    poll_interval_s: float = Field(0.01, gt=0)
    position_tolerance_m: float = Field(
        5e-4, gt=0, description="An opening this close to the target counts as reached"
    )

    @model_validator(mode="after")
    def _fits_registers(self) -> ModbusGripperConfig:
        for label, value in (
            ("open_width_m", self.open_width_m * self.position_counts_per_m),
            ("close_width_m", self.close_width_m * self.position_counts_per_m),
            ("grip_force_n", self.grip_force_n * self.force_counts_per_n),
        ):
            if round(value) > 0xFFFF:
                raise ValueError(f"{label} is {round(value)} counts, more than a register holds")
        return self


@dataclass(frozen=True)
class GripperStatus:
    width_m: float
    done: bool
    holding: bool
    fault: bool


class ModbusGripper:
    """A Modbus TCP gripper; implements ``Gripper``.

    The TCP connection is opened on first use or by :meth:`connect` and closed by
    :meth:`close`; :meth:`grip` closes the fingers and :meth:`release` opens them.
    """

    def __init__(self, config: ModbusGripperConfig) -> None:
        self.config = config
        self.name = config.name
        self._client = ModbusTcpClient(
            config.host,
            port=config.port,
            timeout=config.request_timeout_s,
            retries=0,
            # Reconnection is the driver's decision, made on the next call.
            reconnect_delay=0,
        )

    def connect(self) -> None:
        if not self._client.connect():
            raise GripperConnectionError(
                f"{self.name}: cannot connect to Modbus gripper at {self._where()}"
            )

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
        """Open to ``open_width_m`` and wait until the motion is done."""
        self._move(self.config.open_width_m)

    def grip(self) -> bool:
        """Close to ``close_width_m`` at ``grip_force_n``; True if an object is held."""
        return self._move(self.config.close_width_m).holding

    def is_holding(self) -> bool:
        return self.status().holding

    # -- diagnostics -----------------------------------------------------------------

    def status(self) -> GripperStatus:
        """Read the position and status registers; raises on a fault bit."""
        regs, bits = self.config.registers, self.config.status_bits
        position = self._read(regs.position)
        word = self._read(regs.status)
        status = GripperStatus(
            width_m=position / self.config.position_counts_per_m,
            done=bool(word >> bits.done & 1),
            holding=bool(word >> bits.holding & 1),
            fault=bool(word >> bits.fault & 1),
        )
        if status.fault:
            raise GripperFaultError(
                f"{self.name}: gripper at {self._where()} reports a fault "
                f"(status word 0x{word:04X}); clear it on the gripper before going on"
            )
        return status

    # -- internals -------------------------------------------------------------------

    def _where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

    def _move(self, width_m: float) -> GripperStatus:
        cfg, regs = self.config, self.config.registers
        self._write(regs.position_target, round(width_m * cfg.position_counts_per_m))
        self._write(regs.force, round(cfg.grip_force_n * cfg.force_counts_per_n))
        self._write(regs.command, cfg.move_command)
        deadline = time.monotonic() + cfg.motion_timeout_s
        # The done bit of the previous motion can still be set for a cycle after the
        # command is written, so done alone proves nothing until it was seen cleared,
        # unless the fingers already are where this move ends (a repeated open or close).
        closing = width_m < cfg.open_width_m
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

    def _read(self, address: int) -> int:
        if self.config.registers.feedback_table == "input":
            read = self._client.read_input_registers
        else:
            read = self._client.read_holding_registers
        response = self._request(
            f"reading register {address}",
            lambda: read(address, count=1, device_id=self.config.device_id),
        )
        return response.registers[0]

    def _write(self, address: int, value: int) -> None:
        self._request(
            f"writing {value} to register {address}",
            lambda: self._client.write_register(address, value, device_id=self.config.device_id),
        )

    def _request(self, what: str, call: Callable[[], _T]) -> _T:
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
