"""The ATI RDT driver against the fake sensor over real loopback UDP sockets."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from robot_client.calibration import fit_homography
from robot_client.cell import Cell
from robot_client.devices import ForceTorqueSensor, Wrench
from robot_client.drivers.ati import (
    FORCE_UNITS,
    TORQUE_UNITS,
    AtiCalibrationError,
    AtiError,
    AtiRdtSensor,
    AtiSensorConfig,
    RdtCommand,
    RdtProtocolError,
    RdtRecord,
    SensorFaultError,
    SensorUnreachableError,
    StaleSensorError,
    classify_status,
    decode_record,
    decode_request,
    describe_status,
    encode_record,
    encode_request,
    parse_calibration_page,
)
from robot_client.executor import ThreadedExecutor
from robot_client.fakes.rdt import FakeRdtSensor
from robot_client.motion import plan_move

LOAD = Wrench(1.5, -2.25, 9.75, 0.125, -0.5, 0.0625)


def _config(fake: FakeRdtSensor, **overrides) -> AtiSensorConfig:
    host, port = fake.address
    # Generous staleness: the test machine's cores are shared, a 100 ms stall happens.
    values = {"host": host, "port": port, "stale_after_s": 1.0, "start_timeout_s": 2.0}
    if overrides.get("calibration") != "config" and "http_port" not in overrides:
        values["http_port"] = fake.http_address[1]
    return AtiSensorConfig(**(values | overrides))


# Counts given in the config: no web server is asked (a port that has none).
STATED = {"calibration": "config", "counts_per_force": 1e6, "counts_per_torque": 1e6}


@pytest.fixture
def fake():
    with FakeRdtSensor(LOAD, rate_hz=200) as peer:
        yield peer


def _assert_wrench(actual: Wrench, expected: Wrench, tol: float = 1e-6) -> None:
    for axis in ("fx", "fy", "fz", "tx", "ty", "tz"):
        assert getattr(actual, axis) == pytest.approx(getattr(expected, axis), abs=tol), axis


def _wait_until(condition, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def test_request_bytes_follow_the_rdt_layout():
    assert encode_request(RdtCommand.START_REALTIME) == bytes.fromhex("1234000200000000")
    assert encode_request(RdtCommand.STOP) == bytes.fromhex("1234000000000000")
    assert encode_request(RdtCommand.SET_SOFTWARE_BIAS, 10) == bytes.fromhex("123400420000000a")
    assert decode_request(bytes.fromhex("123400020000000a")) == (2, 10)


def test_record_bytes_are_big_endian_with_signed_counts():
    data = bytes.fromhex("000000070000010200000000000f4240fff0bdc000000001ffffffff0000000080000000")
    record = decode_record(data)
    assert record == RdtRecord(7, 0x102, 0, (1_000_000, -1_000_000, 1, -1, 0, -(2**31)))
    assert encode_record(record) == data


@pytest.mark.parametrize("length", [0, 35, 37])
def test_a_truncated_or_padded_record_is_refused(length):
    with pytest.raises(RdtProtocolError, match="36 bytes"):
        decode_record(bytes(length))


def test_a_request_with_a_wrong_header_is_refused():
    with pytest.raises(RdtProtocolError, match="header"):
        decode_request(bytes.fromhex("4321000200000000"))
    with pytest.raises(RdtProtocolError, match="8 bytes"):
        decode_request(bytes(7))


def test_streams_and_converts_counts_to_newtons(fake):
    with AtiRdtSensor(_config(fake)) as sensor:
        assert isinstance(sensor, ForceTorqueSensor)
        _assert_wrench(sensor.read(), LOAD)
        samples = sensor.wait_for_records(10, timeout_s=2.0)
        assert len(samples) == 10
        assert samples[-1].timestamp > samples[0].timestamp
        fake.set_wrench(Wrench(0.0, 0.0, -0.8, 0.0, 0.0, 0.0))
        _wait_until(lambda: sensor.read().fz == pytest.approx(-0.8))
        assert sensor.stats.received >= 11
    assert fake.requests[0] == (RdtCommand.START_REALTIME, 0)
    assert fake.requests[-1] == (RdtCommand.STOP, 0)


def test_uses_the_configured_counts_per_unit():
    # The fake's calibration is twice as fine as the one configured on the driver.
    with (
        FakeRdtSensor(LOAD, counts_per_force=2e6, counts_per_torque=4e6, rate_hz=200) as fake,
        AtiRdtSensor(_config(fake, **STATED)) as sensor,
    ):
        reading = sensor.read()
    assert reading.fz == pytest.approx(2 * LOAD.fz)
    assert reading.tx == pytest.approx(4 * LOAD.tx)
    assert fake.pages == []  # the config's counts: the web server was not asked


def test_bias_zeroes_the_current_load(fake):
    with AtiRdtSensor(_config(fake)) as sensor:
        sensor.bias()
        _assert_wrench(sensor.read(), Wrench(0, 0, 0, 0, 0, 0))
        fake.set_wrench(Wrench(LOAD.fx, LOAD.fy, LOAD.fz + 0.8, LOAD.tx, LOAD.ty, LOAD.tz))
        _wait_until(lambda: sensor.read().fz == pytest.approx(0.8))
    assert (RdtCommand.SET_SOFTWARE_BIAS, 0) in fake.requests


def test_lost_records_are_counted(fake):
    fake.drop([5, 6, 7, 12])
    with AtiRdtSensor(_config(fake)) as sensor:
        sensor.wait_for_records(20, timeout_s=2.0)
        stats = sensor.stats
    assert stats.lost == 4
    assert stats.out_of_order == 0


def test_out_of_order_records_are_counted_and_not_reported_as_lost(fake):
    fake.delay([8, 15])
    with AtiRdtSensor(_config(fake)) as sensor:
        sensor.wait_for_records(20, timeout_s=2.0)
        stats = sensor.stats
    assert stats.out_of_order == 2
    assert stats.lost == 0


def test_accounting_follows_the_sequence_through_its_u32_rollover():
    wrap = 2**32
    with FakeRdtSensor(LOAD, rate_hz=200, first_rdt_sequence=wrap - 3) as fake:
        fake.drop([0, 3])
        fake.delay([wrap - 1])
        with AtiRdtSensor(_config(fake)) as sensor:
            sensor.wait_for_records(8, timeout_s=2.0)
            stats = sensor.stats
    assert stats.lost == 2
    assert stats.out_of_order == 1
    assert stats.duplicates == 0


def test_a_late_record_never_replaces_the_newest_sample(fake):
    fake.delay([6])
    with AtiRdtSensor(_config(fake)) as sensor:
        fake.set_wrench(Wrench(0, 0, 5.0, 0, 0, 0))
        samples = sensor.wait_for_records(12, timeout_s=2.0)
        _wait_until(lambda: sensor.stats.out_of_order == 1)
        latest = sensor.read()
    assert latest.timestamp >= samples[-1].timestamp
    assert latest.fz == pytest.approx(5.0)


def test_a_fault_status_is_latched_until_cleared(fake):
    with AtiRdtSensor(_config(fake)) as sensor:
        fake.set_status(0x8000_0001)
        _wait_until(lambda: _faulted(sensor))
        with pytest.raises(SensorFaultError, match="0x80000001") as raised:
            sensor.read()
        assert raised.value.status == 0x8000_0001
        fake.set_status(0)
        healthy_from = sensor.stats.received
        _wait_until(lambda: sensor.stats.received > healthy_from + 3)
        with pytest.raises(SensorFaultError):
            sensor.read()  # healthy records since, but the fault stays latched
        sensor.clear_fault()
        _assert_wrench(sensor.read(), LOAD)


def _faulted(sensor: AtiRdtSensor) -> bool:
    try:
        sensor.read()
    except SensorFaultError:
        return True
    return False


def test_a_fault_while_collecting_samples_is_raised(fake):
    fake.set_status(0x4000_0000)
    with pytest.raises(SensorFaultError, match="0x40000000"), AtiRdtSensor(_config(fake)):
        pass


def test_a_stale_stream_raises_and_recovers(fake):
    with AtiRdtSensor(_config(fake, stale_after_s=0.15)) as sensor:
        sensor.read()
        fake.halt_stream()
        time.sleep(0.3)
        with pytest.raises(StaleSensorError, match="ms old"):
            sensor.read()
        fake.halt_stream(False)
        _wait_until(lambda: sensor.stats.received > 0 and _is_fresh(sensor))


def _is_fresh(sensor: AtiRdtSensor) -> bool:
    try:
        sensor.read()
    except StaleSensorError:
        return False
    return True


def test_a_malformed_datagram_is_counted_and_the_stream_goes_on(fake):
    with AtiRdtSensor(_config(fake)) as sensor:
        fake.send_raw(b"\x12\x34 not a record")
        _wait_until(lambda: sensor.stats.malformed == 1)
        sensor.wait_for_records(3, timeout_s=2.0)
        _assert_wrench(sensor.read(), LOAD)


def test_a_refused_port_gives_a_clear_error():
    closed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    closed.bind(("127.0.0.1", 0))
    port = closed.getsockname()[1]
    closed.close()
    config = AtiSensorConfig(host="127.0.0.1", port=port, start_timeout_s=2.0, **STATED)
    with pytest.raises(SensorUnreachableError, match="refused"):
        AtiRdtSensor(config).connect()


def test_a_silent_peer_times_out_with_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        host, port = silent.getsockname()
        config = AtiSensorConfig(host=host, port=port, start_timeout_s=0.2, **STATED)
        with pytest.raises(
            SensorUnreachableError, match=r"got 0 of 1 RDT records .* 0.2 s \(10 start requests"
        ):
            AtiRdtSensor(config).connect()
        # netft_rdt_driver's retry: every start request went out, none answered
        starts = [silent.recv(64) for _ in range(10)]
        assert starts == [encode_request(RdtCommand.START_REALTIME)] * 10


def test_a_stream_that_ends_reports_how_many_records_came(fake):
    with AtiRdtSensor(_config(fake)) as sensor:
        fake.halt_stream()
        with pytest.raises(SensorUnreachableError, match="of 5 RDT records"):
            sensor.wait_for_records(5, timeout_s=0.2)


def test_reading_before_connect_is_an_error(fake):
    sensor = AtiRdtSensor(_config(fake))
    assert isinstance(sensor, ForceTorqueSensor) and not sensor.is_connected
    with pytest.raises(AtiError, match=r"connect\(\) first"):
        sensor.read()
    sensor.connect()
    assert sensor.is_connected
    sensor.close()
    assert not sensor.is_connected
    with pytest.raises(AtiError, match=r"connect\(\) first"):
        sensor.bias()
    sensor.close()  # closing again is a no-op


def test_config_rejects_impossible_values():
    with pytest.raises(ValueError):
        AtiSensorConfig(host="127.0.0.1", counts_per_force=0)
    with pytest.raises(ValueError):
        AtiSensorConfig(host="127.0.0.1", port=70000)
    with pytest.raises(ValueError, match="counts_per_forse"):
        AtiSensorConfig(host="127.0.0.1", counts_per_forse=1e6)
    with pytest.raises(ValueError, match="needs counts_per_force and counts_per_torque"):
        AtiSensorConfig(host="127.0.0.1", calibration="config", counts_per_force=1e6)
    with pytest.raises(ValueError, match="unknown force unit 'newton'; one of N, kN"):
        AtiSensorConfig(host="127.0.0.1", force_unit="newton")
    with pytest.raises(ValueError, match="unknown torque unit 'Nmm2'; one of Nm, N-m"):
        AtiSensorConfig(host="127.0.0.1", torque_unit="Nmm2")
    defaults = AtiSensorConfig(host="192.168.1.1")
    assert (defaults.port, defaults.http_port, defaults.calibration) == (49152, 80, "sensor")


# --- the calibration, read from the sensor ----------------------------------------------


def test_units_convert_as_nist_defines_them():
    # NIST SP 811, appendix B: 1 lbf = 4.448222 N, 1 lbf·in = 0.1129848 N·m,
    # 1 lbf·ft = 1.355818 N·m, 1 kgf = 9.80665 N, 1 kgf·cm = 0.0980665 N·m
    assert FORCE_UNITS["lbf"] == pytest.approx(4.448222, abs=1e-6)
    assert FORCE_UNITS["kgf"] == 9.80665
    assert TORQUE_UNITS["lbf-in"] == pytest.approx(0.1129848, abs=1e-7)
    assert TORQUE_UNITS["lbf-ft"] == pytest.approx(1.355818, abs=1e-6)
    assert TORQUE_UNITS["kgf-cm"] == pytest.approx(0.0980665, abs=1e-9)
    assert TORQUE_UNITS["Nmm"] == TORQUE_UNITS["N-mm"] == 0.001
    assert TORQUE_UNITS["Nm"] == TORQUE_UNITS["N-m"] == 1.0


def test_a_calibration_in_lbf_and_lbf_in_reads_newtons_and_newton_metres():
    with (
        FakeRdtSensor(LOAD, force_unit="lbf", torque_unit="lbf-in", rate_hz=200) as fake,
        AtiRdtSensor(_config(fake)) as sensor,
    ):
        reading = sensor.read()
        calibration = sensor.calibration
    # 1,000,000 counts per lbf resolve 4.4 µN, per lbf·in 0.11 µN·m
    _assert_wrench(reading, LOAD, tol=1e-5)
    assert (calibration.force_unit, calibration.torque_unit) == ("lbf", "lbf-in")
    assert calibration.newtons_per_count == pytest.approx(4.448222e-6, rel=1e-6)
    assert fake.pages[0] == "/netftapi2.xml"


@pytest.mark.parametrize(
    ("force_unit", "torque_unit", "cpf", "cpt"),
    [("N", "Nmm", 1e6, 1e3), ("kgf", "kgf-cm", 5e5, 2e5), ("klbf", "lbf-ft", 1e9, 1e7)],
)
def test_every_unit_the_sensor_offers_reads_si(force_unit, torque_unit, cpf, cpt):
    with FakeRdtSensor(
        LOAD, force_unit=force_unit, torque_unit=torque_unit,
        counts_per_force=cpf, counts_per_torque=cpt, rate_hz=200,
    ) as fake, AtiRdtSensor(_config(fake)) as sensor:  # fmt: skip
        _assert_wrench(sensor.read(), LOAD, tol=2e-3)


def test_the_active_configuration_is_the_one_read():
    # Configuration 0 says N and N·m; the sensor runs configuration 3, in lbf and lbf·in.
    with (
        FakeRdtSensor(
            LOAD, force_unit="lbf", torque_unit="lbf-in", active_config=3, rate_hz=200
        ) as fake,
        AtiRdtSensor(_config(fake)) as sensor,
    ):
        _assert_wrench(sensor.read(), LOAD, tol=1e-5)
        assert sensor.calibration.config_index == 3
    assert fake.pages == ["/netftapi2.xml", "/netftapi2.xml?index=3"]


def test_an_unknown_unit_is_refused_in_one_line():
    with FakeRdtSensor(LOAD, force_unit="newtons", rate_hz=200) as fake:
        sensor = AtiRdtSensor(_config(fake))
        with pytest.raises(AtiCalibrationError) as raised:
            sensor.connect()
        assert not sensor.is_connected
    message = str(raised.value)
    assert "\n" not in message
    assert message.startswith("ft: unknown force unit 'newtons' (this driver knows N, kN, lbf")
    assert fake.requests == []  # refused before any RDT request
    with (
        FakeRdtSensor(LOAD, torque_unit="in-lb", rate_hz=200) as fake,
        pytest.raises(AtiCalibrationError, match="unknown torque unit 'in-lb'"),
    ):
        AtiRdtSensor(_config(fake)).connect()


def test_counts_in_the_config_are_checked_against_the_sensor():
    with FakeRdtSensor(LOAD, force_unit="lbf", torque_unit="lbf-in", rate_hz=200) as fake:
        # the config expects N and N·m: the sensor's lbf is refused, not read as newtons
        stated = {"counts_per_force": 1e6, "counts_per_torque": 1e6}
        with pytest.raises(
            AtiCalibrationError,
            match=r"config says 1e\+06 counts per N but the sensor at .* reports "
            r"1e\+06 counts per lbf \(force\)",
        ):
            AtiRdtSensor(_config(fake, **stated)).connect()
        agreeing = stated | {"force_unit": "lbf", "torque_unit": "lbf-in"}
        with AtiRdtSensor(_config(fake, **agreeing)) as sensor:
            _assert_wrench(sensor.read(), LOAD, tol=1e-5)


def test_an_unreachable_web_server_is_a_clear_error():
    with FakeRdtSensor(LOAD, rate_hz=200, serve_http=False) as fake:
        with socket.socket() as probe:  # a TCP port nobody listens on
            probe.bind(("127.0.0.1", 0))
            closed = probe.getsockname()[1]
        config = _config(fake, calibration="sensor", http_port=closed, http_timeout_s=0.5)
        with pytest.raises(SensorUnreachableError, match=r"cannot read the calibration from"):
            AtiRdtSensor(config).connect()
        with AtiRdtSensor(_config(fake, **STATED)) as sensor:  # the way around it
            _assert_wrench(sensor.read(), LOAD)


def test_a_page_without_the_calibration_is_refused():
    page = "<netft><cfgcpf>1000000</cfgcpf><cfgcpt>x</cfgcpt><scfgfu>N</scfgfu></netft>"
    with pytest.raises(AtiCalibrationError, match=r"<cfgcpt> is 'x', not a number"):
        parse_calibration_page(page)
    with pytest.raises(AtiCalibrationError, match="has no <scfgtu>"):
        parse_calibration_page(page.replace("x", "1000"))
    with pytest.raises(AtiCalibrationError, match="not XML"):
        parse_calibration_page("<html>login</html")
    ok = parse_calibration_page(
        page.replace("x", "1000").replace("</netft>", "<scfgtu>Nm</scfgtu></netft>")
    )
    assert (ok.counts_per_torque, ok.torque_unit, ok.config_index) == (1000.0, "Nm", None)


# --- the status word: warnings go on, faults stop ---------------------------------------


@pytest.mark.parametrize(
    ("status", "kind"),
    [
        (0, "healthy"),
        (0x0001_0000, "warning"),  # Ethernet Axia: monitor condition latched alone
        (0x8001_0000, "warning"),  # Net F/T: with the summary bit (pyNetFT's warning)
        (0x8000_0001, "fault"),  # temperature
        (0x8000_0004, "fault"),  # broken gage
        (0x8000_0008, "fault"),  # busy
        (0xC000_0000, "fault"),  # F/T out of range
        (0x8801_0000, "fault"),  # gage out of range beside a monitor condition
        (0x1000_0000, "fault"),  # simulated error: ATI's way to test that errors stop
        (0x0000_0400, "fault"),  # a reserved bit
    ],
)
def test_status_words_are_classed_as_the_manual_classes_them(status, kind):
    assert classify_status(status) == kind


def test_status_bits_are_named():
    assert describe_status(0x8000_0005) == "any error, broken gage, temperature"
    assert describe_status(0x0001_0000) == "monitor condition latched"
    assert describe_status(0x0000_0400) == "reserved bit 10"


def test_a_warning_is_logged_once_and_the_stream_goes_on(fake, caplog):
    with AtiRdtSensor(_config(fake)) as sensor, caplog.at_level("WARNING"):
        fake.set_status(0x0001_0000)
        _wait_until(lambda: sensor.warning_status == 0x0001_0000)
        sensor.wait_for_records(10, timeout_s=2.0)  # would raise on a fault
        _assert_wrench(sensor.read(), LOAD)
        warnings = [r for r in caplog.records if "0x00010000" in r.getMessage()]
        assert len(warnings) == 1  # once, not once per record
        assert "monitor condition latched" in warnings[0].getMessage()
        fake.set_status(0)
        _wait_until(lambda: sensor.warning_status == 0)
        fake.set_status(0x8000_0004)
        _wait_until(lambda: _faulted(sensor))
        with pytest.raises(SensorFaultError, match=r"0x80000004 \(any error, broken gage"):
            sensor.read()


def test_a_lost_start_request_is_sent_again(fake):
    fake.lose_start_requests(3)
    with AtiRdtSensor(_config(fake)) as sensor:
        _assert_wrench(sensor.read(), LOAD)
        assert sensor.stats.start_requests == 4
        assert sensor.stats.lost == 0
    assert [c for c, _ in fake.requests].count(RdtCommand.START_REALTIME) == 4


# --- the cell: a warning does not stop it, a fault does ----------------------------------


class _TimedArm:
    """An arm that takes each point at its controller cycle, like an RC8 in slave mode."""

    cycle_s = 0.008

    def __init__(self, name: str, position) -> None:
        self.name = name
        self.position = np.asarray(position, dtype=float)
        self.received = 0
        self.halted = 0
        self.is_connected = True
        self.on_point = None

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def tool_position(self) -> np.ndarray:
        return self.position.copy()

    def stream(self, positions, guard=None) -> None:
        for p in positions:
            if guard is not None:
                guard()
            time.sleep(self.cycle_s)
            self.received += 1
            self.position = np.array(p)
            if self.on_point is not None:
                self.on_point(self.received)

    def halt(self) -> None:
        self.halted += 1


class _Stub:
    def __init__(self, name: str) -> None:
        self.name = name
        self.is_connected = True

    def connect(self) -> None: ...

    def close(self) -> None: ...


def _cell_on(left_ft: AtiRdtSensor, right_ft: AtiRdtSensor):
    left, right = _TimedArm("left", (0.3, 0.0, 0.3)), _TimedArm("right", (0.9, 0.0, 0.3))
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    cell = Cell(
        left_arm=left, right_arm=right,
        left_gripper=_Stub("hand-left"), right_gripper=_Stub("hand-right"),
        left_ft=left_ft, right_ft=right_ft, camera=_Stub("camera"),
        calibration=fit_homography(square, square), executor=ThreadedExecutor(left, right),
    )  # fmt: skip
    # 0.1 m at 0.25 m/s: about 50 cycles, 0.4 s
    move = plan_move(
        (0.3, 0.0, 0.3), (0.9, 0.0, 0.3), (0.3, 0.1, 0.3), (0.9, 0.1, 0.3), 0.25, 0.008
    )
    return cell, left, right, move


def test_a_status_warning_does_not_stop_the_cell_and_a_fault_does(caplog):
    calm = Wrench(0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
    with (
        FakeRdtSensor(calm, force_unit="lbf", torque_unit="lbf-in", rate_hz=500) as fake_l,
        FakeRdtSensor(calm, rate_hz=500) as fake_r,
        AtiRdtSensor(_config(fake_l, name="left-ft")) as left_ft,
        AtiRdtSensor(_config(fake_r, name="right-ft")) as right_ft,
    ):
        cell, left, right, move = _cell_on(left_ft, right_ft)
        fake_l.set_status(0x0001_0000)  # a threshold tripped on the left sensor
        _wait_until(lambda: left_ft.warning_status)
        cell.move(move)  # the whole move runs
        assert left.received == len(move) - 1 and left.halted == right.halted == 0
        assert any("left-ft" in r.getMessage() and "warning" in r.getMessage()
                   for r in caplog.records)  # fmt: skip

        back = plan_move(
            left.position, right.position, (0.3, 0.0, 0.3), (0.9, 0.0, 0.3), 0.25, 0.008
        )
        left.received = 0
        left.on_point = lambda n: n == 10 and fake_r.set_status(0x8000_0004)  # a broken gage
        with pytest.raises(SensorFaultError, match=r"right-ft: .*0x80000004"):
            cell.move(back)
        assert left.received < len(back) - 5  # stopped within a few cycles of the fault
        assert left.halted >= 1 and right.halted >= 1
