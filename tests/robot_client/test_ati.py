"""The ATI RDT driver against the fake sensor over real loopback UDP sockets."""

from __future__ import annotations

import socket
import time

import pytest

from robot_client.devices import ForceTorqueSensor, Wrench
from robot_client.drivers.ati import (
    AtiError,
    AtiRdtSensor,
    AtiSensorConfig,
    RdtCommand,
    RdtProtocolError,
    RdtRecord,
    SensorFaultError,
    SensorUnreachableError,
    StaleSensorError,
    decode_record,
    decode_request,
    encode_record,
    encode_request,
)
from robot_client.fakes.rdt import FakeRdtSensor

LOAD = Wrench(1.5, -2.25, 9.75, 0.125, -0.5, 0.0625)


def _config(fake: FakeRdtSensor, **overrides) -> AtiSensorConfig:
    host, port = fake.address
    # Generous staleness: the test machine's cores are shared, a 100 ms stall happens.
    values = {"host": host, "port": port, "stale_after_s": 1.0, "start_timeout_s": 2.0}
    return AtiSensorConfig(**(values | overrides))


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
    with FakeRdtSensor(LOAD, counts_per_force=2e6, counts_per_torque=4e6, rate_hz=200) as fake:
        config = _config(fake, counts_per_force=1e6, counts_per_torque=1e6)
        with AtiRdtSensor(config) as sensor:
            reading = sensor.read()
    assert reading.fz == pytest.approx(2 * LOAD.fz)
    assert reading.tx == pytest.approx(4 * LOAD.tx)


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
    sensor = AtiRdtSensor(AtiSensorConfig(host="127.0.0.1", port=port, start_timeout_s=2.0))
    with pytest.raises(SensorUnreachableError, match="refused"):
        sensor.connect()


def test_a_silent_peer_times_out_with_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        host, port = silent.getsockname()
        sensor = AtiRdtSensor(AtiSensorConfig(host=host, port=port, start_timeout_s=0.2))
        with pytest.raises(SensorUnreachableError, match=r"got 0 of 1 RDT records .* 0.2 s"):
            sensor.connect()
        assert silent.recv(64) == encode_request(RdtCommand.START_REALTIME)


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
    assert AtiSensorConfig(host="192.168.1.1").port == 49152
