"""A fake electric gripper that speaks Modbus TCP on a loopback socket, for dry runs.

It serves the default register map of ``robot_client.drivers.modbus_gripper``
(``GripperRegisterMap``: command 0, position target 1, force 2, position 3, status 4, all
holding registers; ``GripperStatusBits``: done 0, holding 1, fault 2) through pymodbus'
own server. A move command (1) sends the fingers toward the target at a fixed speed;
closing on an object ``object_width_m`` wide stops there and reports holding, as a real
gripper closing on a garment does.
"""

from __future__ import annotations

import asyncio
import threading
import time

from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from robot_client.drivers.modbus_gripper import GripperRegisterMap, GripperStatusBits


class FakeModbusGripper:
    """The gripper in its own thread and event loop; use as a context manager."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        object_width_m: float | None = 0.004,
        speed_m_s: float = 0.5,
        counts_per_m: float = 1e4,
        open_width_m: float = 0.03,
    ) -> None:
        self.registers = GripperRegisterMap()
        self.bits = GripperStatusBits()
        self.host, self.requested_port = host, port
        self.object_width_m = object_width_m
        self.counts_per_m = counts_per_m
        self.speed_counts_s = speed_m_s * counts_per_m
        self.fault = False
        self.moves = 0
        self._position = open_width_m * counts_per_m
        self._target = self._position
        self._moving = False
        self._holding = False
        self._last = time.monotonic()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="fake-gripper", daemon=True)
        self._server: ModbusTcpServer | None = None

    def start(self) -> FakeModbusGripper:
        self._thread.start()
        if not self._ready.wait(10) or self._error is not None:
            raise OSError(
                f"the fake gripper did not start on {self.host}:{self.requested_port}: {self._error}"
            )
        return self

    def __enter__(self) -> FakeModbusGripper:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        assert self._server is not None
        return self._server.transport.sockets[0].getsockname()[1]

    def stop(self) -> None:
        if self._thread.is_alive() and self._server is not None:
            asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop).result(5)
            self._thread.join(5)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported by start()
            self._error = exc
            self._ready.set()

    async def _serve(self) -> None:
        block = SimData(0, count=5, values=0, datatype=DataType.REGISTERS)
        device = SimDevice(id=0, simdata=[block], action=self._on_access)
        self._server = ModbusTcpServer(device, address=(self.host, self.requested_port))
        await self._server.serve_forever(background=True)
        self._ready.set()
        await self._server.serving

    async def _on_access(self, _fc, start, _address, _count, registers, _values):
        now = time.monotonic()
        dt, self._last = now - self._last, now
        reg = {
            name: getattr(self.registers, name) - start
            for name in ("command", "position_target", "force", "position", "status")
        }
        if registers[reg["command"]] == 1:
            registers[reg["command"]] = 0
            self._target = float(registers[reg["position_target"]])
            self.moves += 1
            self._moving, self._holding = True, False
        if self._moving:
            step = self.speed_counts_s * dt
            stop_at = self._target
            closing = self._target < self._position
            if closing and self.object_width_m is not None:
                stop_at = max(self._target, self.object_width_m * self.counts_per_m)
            if abs(stop_at - self._position) <= step:
                self._position = stop_at
                self._moving = False
                self._holding = closing and stop_at > self._target
            else:
                self._position += step if stop_at > self._position else -step
        word = (not self._moving) << self.bits.done
        word |= self._holding << self.bits.holding
        word |= self.fault << self.bits.fault
        registers[reg["status"]] = word
        registers[reg["position"]] = round(self._position)
