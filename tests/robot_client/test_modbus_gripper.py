"""The Modbus gripper driver, word layout, against a gripper model on pymodbus' own TCP
server (an implementation of the Modbus server side that is not ours), and against the
project's fake; the Robotiq map is tested in test_robotiq_gripper.py."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from robot_client.devices import Gripper
from robot_client.drivers.modbus_gripper import (
    GripperConnectionError,
    GripperFaultError,
    GripperModbusError,
    GripperRegisterMap,
    GripperStatusBits,
    GripperTimeoutError,
    ModbusGripper,
    ModbusGripperConfig,
    WordMap,
)
from robot_client.fakes.gripper import FakeModbusGripper, move_fingers

COUNTS_PER_M = 1e4
# A map unlike the defaults, to show that the driver follows the configuration.
REGISTERS = GripperRegisterMap(command=20, position_target=22, force=21, position=25, status=24)
BITS = GripperStatusBits(done=3, holding=7, fault=15)


class GripperPeer:
    """A gripper on a real Modbus TCP socket: the fingers move toward the target at a
    fixed speed, stop on an object narrower than the target and then report holding (the
    fake's ``move_fingers``; the Modbus server side is pymodbus')."""

    def __init__(
        self,
        registers: GripperRegisterMap = REGISTERS,
        bits: GripperStatusBits = BITS,
        *,
        object_width_m: float | None = None,
        speed_m_s: float = 0.5,
        act_on_writes: bool = False,
    ) -> None:
        self.registers, self.bits = registers, bits
        # pymodbus answers FC06 with the register as its action leaves it; a peer that
        # clears the command word in the action of the write itself does not echo.
        self.act_on_writes = act_on_writes
        self.object_width_m = object_width_m
        self.speed_counts_s = speed_m_s * COUNTS_PER_M
        self.fault = False
        self.forces: list[int] = []  # force register at each accepted move
        self._position = 0.0
        self._target = 0.0
        self._moving = False
        self._holding = False
        self._last = time.monotonic()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._server: ModbusTcpServer | None = None

    def __enter__(self) -> GripperPeer:
        self._thread.start()
        assert self._ready.wait(5), "Modbus server did not start"
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.shutdown()

    @property
    def port(self) -> int:
        assert self._server is not None
        return self._server.transport.sockets[0].getsockname()[1]

    def shutdown(self) -> None:
        if self._thread.is_alive():
            assert self._server is not None
            asyncio.run_coroutine_threadsafe(self._server.shutdown(), self._loop).result(5)
            self._thread.join(5)
            self._loop.close()

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        # Registers 20..27 exist; anything else answers "illegal data address".
        block = SimData(20, count=8, values=0, datatype=DataType.REGISTERS)
        device = SimDevice(id=0, simdata=[block], action=self._on_access)
        self._server = ModbusTcpServer(device, address=("127.0.0.1", 0))
        await self._server.serve_forever(background=True)
        self._ready.set()
        await self._server.serving

    async def _on_access(self, fc, start, _address, _count, registers, _values):
        if fc not in (3, 4) and not self.act_on_writes:
            return  # a command is taken at the next read, so a write reads back as written
        now = time.monotonic()
        dt, self._last = now - self._last, now
        reg = {
            name: getattr(self.registers, name) - start
            for name in ("command", "position_target", "force", "position", "status")
        }
        if registers[reg["command"]] == 1:
            registers[reg["command"]] = 0
            self._target = float(registers[reg["position_target"]])
            self.forces.append(registers[reg["force"]])
            self._moving, self._holding = True, False
        if self._moving:
            width = self.object_width_m
            self._position, self._moving, self._holding = move_fingers(
                self._position,
                self._target,
                self.speed_counts_s * dt,
                None if width is None else width * COUNTS_PER_M,
            )
        word = (not self._moving) << self.bits.done
        word |= self._holding << self.bits.holding
        word |= self.fault << self.bits.fault
        registers[reg["status"]] = word
        registers[reg["position"]] = round(self._position)


MAP = WordMap(
    model="test", registers=REGISTERS, status_bits=BITS,
    position_counts_per_m=COUNTS_PER_M, force_counts_per_n=2.0,
)  # fmt: skip


def _config(port: int, **overrides) -> ModbusGripperConfig:
    values = {
        "host": "127.0.0.1",
        "port": port,
        "map": MAP,
        "grip_force_n": 15.0,
        "open_width_m": 0.03,
    }
    return ModbusGripperConfig(**(values | overrides))


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_release_reaches_the_open_width():
    with GripperPeer() as peer, ModbusGripper(_config(peer.port)) as gripper:
        assert isinstance(gripper, Gripper) and gripper.is_connected
        gripper.release()
        status = gripper.status()
    assert status.width_m == pytest.approx(0.03)
    assert status.done and not status.holding
    assert peer.forces == [30]  # 15 N at 2 counts per newton


def test_repeated_moves_finish_when_the_fingers_are_already_there():
    with GripperPeer(object_width_m=0.012) as peer, ModbusGripper(_config(peer.port)) as gripper:
        gripper.release()
        gripper.release()
        assert gripper.grip() is True
        assert gripper.grip() is True
    assert len(peer.forces) == 4


def test_grip_on_nothing_reports_empty():
    with GripperPeer() as peer, ModbusGripper(_config(peer.port)) as gripper:
        gripper.release()
        assert gripper.grip() is False
        assert gripper.is_holding() is False
        assert gripper.status().width_m == pytest.approx(0.0)


def test_grip_on_an_object_reports_holding_until_released():
    with GripperPeer(object_width_m=0.012) as peer, ModbusGripper(_config(peer.port)) as gripper:
        gripper.release()
        assert gripper.grip() is True
        assert gripper.is_holding() is True
        assert gripper.status().width_m == pytest.approx(0.012)
        gripper.release()
        assert gripper.is_holding() is False


def test_feedback_from_input_registers():
    # pymodbus' shared block serves function code 4 from the same registers.
    registers = REGISTERS.model_copy(update={"feedback_table": "input"})
    with GripperPeer() as peer:
        config = _config(peer.port, map=MAP.model_copy(update={"registers": registers}))
        with ModbusGripper(config) as gripper:
            gripper.release()
            assert gripper.status().width_m == pytest.approx(0.03)


def test_a_fault_bit_raises():
    with GripperPeer() as peer, ModbusGripper(_config(peer.port)) as gripper:
        peer.fault = True
        with pytest.raises(GripperFaultError, match="fault"):
            gripper.grip()


def test_a_motion_that_never_finishes_times_out():
    with GripperPeer(speed_m_s=0.001) as peer:
        gripper = ModbusGripper(_config(peer.port, motion_timeout_s=0.2))
        with (
            gripper,
            pytest.raises(GripperTimeoutError, match=r"30.0 mm did not finish within 0.2 s"),
        ):
            gripper.release()


def test_a_modbus_exception_response_is_a_clear_error():
    registers = REGISTERS.model_copy(update={"status": 90})
    with (
        GripperPeer() as peer,
        ModbusGripper(
            _config(peer.port, map=MAP.model_copy(update={"registers": registers}))
        ) as gripper,
        pytest.raises(GripperModbusError, match=r"register 90.*ILLEGAL_ADDRESS") as raised,
    ):
        gripper.is_holding()
    assert raised.value.exception_code == 2


def test_a_refused_connection_is_a_clear_error():
    gripper = ModbusGripper(_config(_free_port()))
    with pytest.raises(GripperConnectionError, match="cannot connect"):
        gripper.connect()
    with pytest.raises(GripperConnectionError, match="failed"):
        gripper.grip()


def test_a_connection_that_drops_is_a_clear_error():
    with GripperPeer() as peer, ModbusGripper(_config(peer.port)) as gripper:
        gripper.release()
        peer.shutdown()
        with pytest.raises(GripperConnectionError, match=r"127\.0\.0\.1"):
            gripper.grip()


def test_a_peer_that_never_answers_is_a_clear_error():
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        gripper = ModbusGripper(_config(silent.getsockname()[1], request_timeout_s=0.2))
        with gripper, pytest.raises(GripperConnectionError, match="failed"):
            gripper.is_holding()


def test_config_rejects_overlapping_registers_and_overflowing_scales():
    with pytest.raises(ValueError, match="must differ"):
        GripperRegisterMap(command=1, position_target=1)
    with pytest.raises(ValueError, match="different bits"):
        GripperStatusBits(done=1, holding=1)
    with pytest.raises(ValueError, match="holding_bit"):
        ModbusGripperConfig(
            host="127.0.0.1", map={"kind": "words", "status_bits": {"holding_bit": 3}}
        )
    with pytest.raises(ValueError, match="more than a register holds"):
        ModbusGripperConfig(
            host="127.0.0.1", open_width_m=0.1, map={"kind": "words", "position_counts_per_m": 1e6}
        )
    with pytest.raises(ValueError, match="no gripper map 'robotiq-3f'"):
        ModbusGripperConfig(host="127.0.0.1", map="robotiq-3f")
    with pytest.raises(ValueError, match='transport "rtu" needs serial_port'):
        ModbusGripperConfig(map="robotiq-2f-85", transport="rtu")


def test_a_write_reply_that_is_not_an_echo_is_refused():
    # pymodbus' server answers FC06 with the register after its action ran: the command
    # word this peer clears reads 0, not the 1 written; Modbus says the reply is an echo.
    with (
        GripperPeer(act_on_writes=True) as peer,
        ModbusGripper(_config(peer.port)) as gripper,
        pytest.raises(
            GripperModbusError, match=r"register 20 = \[0\]: not the echo Modbus defines"
        ),
    ):
        gripper.release()


def test_the_project_fake_speaks_the_generic_map():
    # the dry run's fake and the driver's defaults: holding registers 0-4, FC06, unit 1
    with FakeModbusGripper(object_width_m=0.004) as fake:
        with ModbusGripper(ModbusGripperConfig(host="127.0.0.1", port=fake.port)) as gripper:
            gripper.release()
            assert gripper.status().width_m == pytest.approx(0.03)
            assert gripper.grip() is True
            assert gripper.status().width_m == pytest.approx(0.004)
            gripper.release()
            assert gripper.is_holding() is False
        assert fake.moves == 3
        # and only its unit: a request for unit 2 gets no answer
        other = ModbusGripper(
            ModbusGripperConfig(
                host="127.0.0.1", port=fake.port, device_id=2, request_timeout_s=0.2
            )
        )
        with other, pytest.raises(GripperConnectionError, match=r"\(unit 2\) failed"):
            other.is_holding()
