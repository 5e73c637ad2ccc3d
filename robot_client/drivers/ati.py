"""ATI force/torque sensor over RDT (Raw Data Transfer, UDP port 49152).

The cell's wrist sensors (ATI Axia80-M8, paper Sec. V-A) stream their readings over
RDT: the client sends 8-byte requests ``>HHI`` (header 0x1234, command, sample count)
and the sensor answers with 36-byte big-endian records (rdt_sequence, ft_sequence,
status, then Fx Fy Fz Tx Ty Tz as int32 counts). The counts are in the units the
sensor is configured for, at its own counts per unit: :class:`AtiRdtSensor` reads them
from the sensor's web server at connect (``netftapi2.xml``: ``cfgcpf``, ``cfgcpt``,
``scfgfu``, ``scfgtu``, the elements ATI's own demo software and the NetFT/pyNetFT
clients read) and converts every record to N and N·m, refusing a unit it does not know.

A receiver thread keeps the newest sample, accounts for lost and out-of-order records
from ``rdt_sequence`` and classes the status word as ATI's manual does: a fault (any
error bit, with the summary bit 31) is latched until cleared and stops the cell, while
"monitor condition latched" (bit 16: a threshold the user set on the sensor tripped) is
a warning that is logged and lets the stream go on. The start request is a single UDP
datagram that can be lost, so it is sent again, as ROS' ``netft_rdt_driver`` does (ten
tries). A sample older than the stale-data limit is refused: stretching stops on 0.8 N
(Sec. V-A-1), so a silent sensor must never look like a slack garment.
"""

from __future__ import annotations

import contextlib
import http.client
import logging
import math
import queue
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from robot_client.devices import Wrench

log = logging.getLogger(__name__)

RDT_HEADER = 0x1234
RDT_DEFAULT_PORT = 49152
HTTP_DEFAULT_PORT = 80
CALIBRATION_PAGE = "/netftapi2.xml"
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")
# rdt_sequence is a u32 that rolls over to 0; a jump of less than half the range is
# a forward step, anything else is a record that arrived after a later one.
_SEQUENCE_MODULUS = 1 << 32
_SEQUENCE_HALF = 1 << 31
# The configuration page is a few kilobytes; pyNetFT refuses more than 64 KiB too.
_MAX_PAGE_BYTES = 65_536

# --- units -------------------------------------------------------------------------------
# The spellings are the sensor's own (scfgfu / scfgtu on netftapi2.xml, as the Net F/T and
# Ethernet Axia manuals list the unit choices and pyNetFT accepts them); each factor is the
# exact SI value from the unit's definition: 1 lb = 0.45359237 kg, g0 = 9.80665 m/s²,
# 1 in = 0.0254 m, 1 ft = 0.3048 m (NIST SP 811).
_G0 = 9.80665
_LBF = 0.45359237 * _G0
FORCE_UNITS: dict[str, float] = {
    "N": 1.0,
    "kN": 1000.0,
    "lbf": _LBF,
    "klbf": 1000.0 * _LBF,
    "kgf": _G0,
    "gf": _G0 / 1000.0,
}
TORQUE_UNITS: dict[str, float] = {
    "Nm": 1.0,
    "N-m": 1.0,
    "Nmm": 0.001,
    "N-mm": 0.001,
    "kN-m": 1000.0,
    "lbf-in": _LBF * 0.0254,
    "lbf-ft": _LBF * 0.3048,
    "kg-cm": _G0 * 0.01,
    "kgf-cm": _G0 * 0.01,
}

# --- the status word -----------------------------------------------------------------------
# Bit names from the Ethernet Axia manual (ATI 9610-05, Table 4.9, the cell's sensor); the
# Net F/T uses the same summary (31) and monitor-condition (16) bits. Every error sets the
# summary bit with its own; "monitor condition latched" appears alone on the Axia and with the
# summary bit on the Net F/T (pyNetFT classes 0x80010000 as a warning), so a word made of
# those two bits only is a warning, and any other non-zero word a fault. Bits the manual
# calls reserved are faults too: the sensor reports something nobody can read.
STATUS_SUMMARY_BIT = 0x8000_0000
STATUS_MONITOR_LATCHED = 0x0001_0000
STATUS_BITS: dict[int, str] = {
    31: "any error",
    30: "F/T out of range",
    29: "calibration checksum error",
    28: "simulated error",
    27: "gage out of range",
    16: "monitor condition latched",
    5: "other error",
    3: "busy",
    2: "broken gage",
    1: "supply voltage",
    0: "temperature",
}
StatusClass = Literal["healthy", "warning", "fault"]


def classify_status(status: int) -> StatusClass:
    """How the cell treats an RDT status word: go on, log and go on, or stop."""
    if status == 0:
        return "healthy"
    if status & STATUS_MONITOR_LATCHED and not status & ~(
        STATUS_MONITOR_LATCHED | STATUS_SUMMARY_BIT
    ):
        return "warning"
    return "fault"


def describe_status(status: int) -> str:
    """The names of the bits set in ``status``, as the manual names them."""
    if status == 0:
        return "healthy"
    names = [
        STATUS_BITS.get(bit, f"reserved bit {bit}")
        for bit in range(31, -1, -1)
        if status >> bit & 1
    ]
    return ", ".join(names)


class RdtCommand(IntEnum):
    """RDT request commands (Ethernet Axia manual, Sec. 12.1)."""

    STOP = 0x0000
    START_REALTIME = 0x0002
    SET_SOFTWARE_BIAS = 0x0042


class AtiError(RuntimeError):
    """Base of every error this driver raises."""


class RdtProtocolError(AtiError):
    """A datagram that is not an RDT request or record."""


class SensorUnreachableError(AtiError):
    """Nothing answered the start request (or the calibration request) in time, or the
    peer refused it."""


class _NoRecordsInTime(SensorUnreachableError):
    """The records did not arrive before the deadline (the peer did not refuse)."""


class AtiCalibrationError(AtiError):
    """The sensor's calibration cannot be read or used: a unit this driver does not know,
    a missing element, or counts that disagree with the cell config."""


class StaleSensorError(AtiError):
    """The newest sample is older than the configured limit."""


class SensorFaultError(AtiError):
    """The sensor reported a fault in its status word; it stays latched until cleared."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class RdtRecord:
    """One decoded RDT record, forces and torques still in counts."""

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]  # Fx Fy Fz Tx Ty Tz


def encode_request(command: RdtCommand | int, sample_count: int = 0) -> bytes:
    """The 8-byte RDT request; ``sample_count`` 0 means "until told to stop"."""
    if not 0 <= sample_count < _SEQUENCE_MODULUS:
        raise ValueError(f"sample_count must fit in a u32, got {sample_count}")
    return REQUEST.pack(RDT_HEADER, int(command), sample_count)


def decode_request(data: bytes) -> tuple[int, int]:
    """(command, sample_count) of an RDT request; raises :class:`RdtProtocolError`."""
    if len(data) != REQUEST.size:
        raise RdtProtocolError(f"RDT request must be {REQUEST.size} bytes, got {len(data)}")
    header, command, sample_count = REQUEST.unpack(data)
    if header != RDT_HEADER:
        raise RdtProtocolError(f"RDT request header must be 0x{RDT_HEADER:04X}, got 0x{header:04X}")
    return command, sample_count


def encode_record(record: RdtRecord) -> bytes:
    return RECORD.pack(record.rdt_sequence, record.ft_sequence, record.status, *record.counts)


def decode_record(data: bytes) -> RdtRecord:
    """Decode one 36-byte record; raises :class:`RdtProtocolError` on any other length."""
    if len(data) != RECORD.size:
        raise RdtProtocolError(f"RDT record must be {RECORD.size} bytes, got {len(data)}")
    rdt_sequence, ft_sequence, status, *counts = RECORD.unpack(data)
    return RdtRecord(rdt_sequence, ft_sequence, status, tuple(counts))


# --- the calibration ------------------------------------------------------------------------


def _unit_factor(table: dict[str, float], unit: str, what: str) -> float:
    try:
        return table[unit]
    except KeyError:
        known = ", ".join(table)
        raise AtiCalibrationError(
            f"unknown {what} unit {unit!r} (this driver knows {known}); "
            "choose one of those on the sensor's configuration page"
        ) from None


@dataclass(frozen=True)
class AtiCalibration:
    """Counts per force and torque unit and the units, as the sensor reports them."""

    counts_per_force: float
    counts_per_torque: float
    force_unit: str
    torque_unit: str
    source: str  # where it came from: the page's URL, or "config"
    product: str = ""
    config_index: int | None = None

    def __post_init__(self) -> None:
        for label, value in (("counts per force", self.counts_per_force),
                             ("counts per torque", self.counts_per_torque)):  # fmt: skip
            if not (math.isfinite(value) and value > 0):
                raise AtiCalibrationError(f"{label} must be a positive number, got {value!r}")
        _unit_factor(FORCE_UNITS, self.force_unit, "force")
        _unit_factor(TORQUE_UNITS, self.torque_unit, "torque")

    @property
    def newtons_per_count(self) -> float:
        return FORCE_UNITS[self.force_unit] / self.counts_per_force

    @property
    def newton_metres_per_count(self) -> float:
        return TORQUE_UNITS[self.torque_unit] / self.counts_per_torque

    def describe(self) -> str:
        where = f" (configuration {self.config_index})" if self.config_index is not None else ""
        return (
            f"{self.counts_per_force:g} counts per {self.force_unit}, "
            f"{self.counts_per_torque:g} counts per {self.torque_unit}{where}"
        )


def parse_calibration_page(text: str | bytes, source: str = "") -> AtiCalibration:
    """The calibration on a ``netftapi2.xml`` page; raises :class:`AtiCalibrationError`."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise AtiCalibrationError(f"{source or 'the page'} is not XML: {exc}") from None

    def element(tag: str) -> str:
        found = root.find(tag) if root.tag != tag else root
        if found is None or not (found.text or "").strip():
            raise AtiCalibrationError(f"{source or 'the page'} has no <{tag}>")
        return (found.text or "").strip()

    def count(tag: str) -> float:
        raw = element(tag)
        try:
            value = float(raw)
        except ValueError:
            raise AtiCalibrationError(f"<{tag}> is {raw!r}, not a number") from None
        if not (math.isfinite(value) and value > 0):
            raise AtiCalibrationError(f"<{tag}> is {raw!r}, not a positive number")
        return value

    index = root.find("setcfgsel")
    config_index = None
    if index is not None and (index.text or "").strip().isdigit():
        config_index = int((index.text or "").strip())
    product = root.find("prodname")
    return AtiCalibration(
        counts_per_force=count("cfgcpf"),
        counts_per_torque=count("cfgcpt"),
        force_unit=element("scfgfu"),
        torque_unit=element("scfgtu"),
        source=source,
        product=(product.text or "").strip() if product is not None else "",
        config_index=config_index,
    )


def _get_page(host: str, port: int, path: str, timeout_s: float) -> bytes:
    """One HTTP GET, with no proxy (the sensor is on the cell's own network)."""
    connection = http.client.HTTPConnection(host, port, timeout=timeout_s)
    try:
        connection.request("GET", path, headers={"Accept": "text/xml"})
        response = connection.getresponse()
        body = response.read(_MAX_PAGE_BYTES + 1)
        if response.status != 200:
            raise AtiCalibrationError(
                f"http://{host}:{port}{path} answered HTTP {response.status} {response.reason}"
            )
        if len(body) > _MAX_PAGE_BYTES:
            raise AtiCalibrationError(f"http://{host}:{port}{path} is over {_MAX_PAGE_BYTES} bytes")
        return body
    finally:
        connection.close()


def read_sensor_calibration(host: str, port: int = HTTP_DEFAULT_PORT, timeout_s: float = 2.0):
    """The active configuration's calibration, read as ATI's demo software reads it: the
    configuration page, then the page of the configuration it selects (``setcfgsel``)."""
    page = f"http://{host}:{port}{CALIBRATION_PAGE}"
    try:
        first = _get_page(host, port, CALIBRATION_PAGE, timeout_s)
        calibration = parse_calibration_page(first, page)
        if calibration.config_index is not None:
            path = f"{CALIBRATION_PAGE}?index={calibration.config_index}"
            selected = parse_calibration_page(
                _get_page(host, port, path, timeout_s), f"http://{host}:{port}{path}"
            )
            # the index page of a configuration need not repeat the selector
            calibration = AtiCalibration(
                selected.counts_per_force,
                selected.counts_per_torque,
                selected.force_unit,
                selected.torque_unit,
                selected.source,
                selected.product or calibration.product,
                calibration.config_index,
            )
    except (OSError, http.client.HTTPException) as exc:
        raise SensorUnreachableError(
            f"cannot read the calibration from {page}: {exc}; check the sensor's address "
            "and web server, or give counts_per_force, counts_per_torque and the units "
            'with calibration = "config"'
        ) from exc
    return calibration


class AtiSensorConfig(BaseModel):
    """One ATI sensor reached over RDT.

    ``calibration = "sensor"`` (the default) reads the counts per unit and the units from the
    sensor's web server at connect; counts given here as well are then checked against the
    sensor's (a cell file that says what it expects). ``calibration = "config"`` takes them
    from here, for a sensor whose web server cannot be reached.
    """

    model_config = ConfigDict(extra="forbid")

    name: str = "ft"
    host: str
    port: int = Field(RDT_DEFAULT_PORT, ge=1, le=65535, description="RDT UDP port")
    http_port: int = Field(
        HTTP_DEFAULT_PORT, ge=1, le=65535, description="The sensor's web server (TCP)"
    )
    calibration: Literal["sensor", "config"] = Field(
        "sensor", description="Read counts per unit and units from the sensor, or from here"
    )
    counts_per_force: float | None = Field(None, gt=0, description="Counts per force unit")
    counts_per_torque: float | None = Field(None, gt=0, description="Counts per torque unit")
    force_unit: str = Field("N", description="The unit of counts_per_force")
    torque_unit: str = Field("Nm", description="The unit of counts_per_torque")
    http_timeout_s: float = Field(2.0, gt=0, description="Per calibration request")
    stale_after_s: float = Field(
        0.1, gt=0, description="read() raises when the newest sample is older than this"
    )
    start_timeout_s: float = Field(1.0, gt=0, description="Wait this long for the first record")
    start_attempts: int = Field(
        10, ge=1, le=100, description="Start requests sent within start_timeout_s (UDP loses some)"
    )
    bias_settle_records: int = Field(
        3, ge=1, description="Records to wait for after a bias, so that read() sees it applied"
    )

    @field_validator("force_unit", "torque_unit")
    @classmethod
    def _known_unit(cls, unit: str, info: ValidationInfo) -> str:
        if info.field_name == "force_unit":
            what, table = "force", FORCE_UNITS
        else:
            what, table = "torque", TORQUE_UNITS
        if unit not in table:
            raise ValueError(f"unknown {what} unit {unit!r}; one of {', '.join(table)}")
        return unit

    @model_validator(mode="after")
    def _config_calibration_is_complete(self) -> AtiSensorConfig:
        if self.calibration == "config" and (
            self.counts_per_force is None or self.counts_per_torque is None
        ):
            raise ValueError('calibration = "config" needs counts_per_force and counts_per_torque')
        return self

    def configured_calibration(self) -> AtiCalibration | None:
        """The calibration this config states, if it states one."""
        if self.counts_per_force is None or self.counts_per_torque is None:
            return None
        return AtiCalibration(
            self.counts_per_force,
            self.counts_per_torque,
            self.force_unit,
            self.torque_unit,
            "config",
        )


@dataclass(frozen=True)
class RdtStats:
    """Stream accounting since the last connect()."""

    received: int  # well-formed records
    lost: int  # rdt_sequence gaps not filled by late records
    out_of_order: int  # records older than one already received
    duplicates: int
    malformed: int  # datagrams that were not 36-byte records
    start_requests: int = 0  # start requests sent by the last connect()
    warning_status: int = 0  # the last warning word seen, 0 once a healthy record follows


class AtiRdtSensor:
    """An ATI F/T sensor streaming over RDT; implements ``ForceTorqueSensor``."""

    def __init__(self, config: AtiSensorConfig) -> None:
        self.config = config
        self.name = config.name
        self.calibration: AtiCalibration | None = None
        self._lock = threading.Lock()
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._listeners: list[queue.SimpleQueue[Wrench]] = []
        self._scale = (1.0, 1.0)
        self._reset_stream_state()

    def _reset_stream_state(self) -> None:
        self._latest: Wrench | None = None
        self._last_sequence: int | None = None
        self._received = 0
        self._lost = 0
        self._out_of_order = 0
        self._duplicates = 0
        self._malformed = 0
        self._starts = 0
        self._latched_status = 0
        self._latched_sequence = 0
        self._warning_status = 0
        self._peer_error: OSError | None = None

    # -- lifecycle -------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._thread is not None

    def connect(self) -> None:
        """Read the calibration, open the socket, ask for realtime streaming (again, until a
        record comes or ``start_attempts`` requests went out) and wait for the first record."""
        if self._thread is not None:
            return
        calibration = self._load_calibration()
        self.calibration = calibration
        self._scale = (calibration.newtons_per_count, calibration.newton_metres_per_count)
        with self._lock:
            self._reset_stream_state()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.connect((self.config.host, self.config.port))
        except OSError as exc:
            sock.close()
            raise SensorUnreachableError(
                f"{self.name}: cannot reach RDT sensor at {self._where()}: {exc}"
            ) from exc
        # A short receive timeout lets the thread notice close() without a wake-up packet.
        sock.settimeout(0.05)
        self._socket = sock
        self._running.set()
        self._thread = threading.Thread(target=self._receive_loop, name=f"rdt-{self.name}")
        self._thread.daemon = True
        self._thread.start()
        try:
            self._start_streaming()
        except AtiError:
            self.close()
            raise

    def close(self) -> None:
        """Ask the sensor to stop streaming and close the socket."""
        if self._thread is None:
            return
        with contextlib.suppress(OSError):
            self._send(RdtCommand.STOP)
        self._running.clear()
        self._thread.join()
        self._thread = None
        assert self._socket is not None
        self._socket.close()
        self._socket = None

    def __enter__(self) -> AtiRdtSensor:
        self.connect()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- ForceTorqueSensor -----------------------------------------------------------

    def bias(self) -> None:
        """Zero the sensor at the current load (RDT "set software bias", 0x42).

        The sensor subtracts the bias from the records it sends next; this waits for
        ``bias_settle_records`` new records so that the next read() is already biased.
        """
        self._require_started("bias")
        self._send(RdtCommand.SET_SOFTWARE_BIAS)
        self.wait_for_records(self.config.bias_settle_records, self.config.start_timeout_s)

    def read(self) -> Wrench:
        """The newest sample in N and N·m, stamped with its ``time.monotonic()`` arrival.

        Raises :class:`SensorFaultError` while a fault status is latched and
        :class:`StaleSensorError` when no record arrived within ``stale_after_s``; a
        warning status (logged when it appears) does neither.
        """
        self._require_started("read")
        with self._lock:
            self._raise_latched_fault()
            latest = self._latest
        assert latest is not None  # connect() returned only after the first record
        age = time.monotonic() - latest.timestamp
        if age > self.config.stale_after_s:
            raise StaleSensorError(
                f"{self.name}: newest record from {self._where()} is {age * 1000:.0f} ms old "
                f"(limit {self.config.stale_after_s * 1000:.0f} ms); the stream stopped"
            )
        return latest

    # -- diagnostics -----------------------------------------------------------------

    def wait_for_records(self, count: int, timeout_s: float) -> list[Wrench]:
        """The next ``count`` records in stream order, waiting at most ``timeout_s``.

        Raises :class:`SensorUnreachableError` when they do not all arrive in time and
        :class:`SensorFaultError` when one of them carries a fault status.
        """
        self._require_started("wait_for_records")
        inbox: queue.SimpleQueue[Wrench] = queue.SimpleQueue()
        with self._lock:
            self._listeners.append(inbox)
        samples: list[Wrench] = []
        deadline = time.monotonic() + timeout_s
        try:
            while len(samples) < count:
                remaining = deadline - time.monotonic()
                try:
                    # Wake up now and then: a refused port should fail at once, not at the deadline.
                    samples.append(inbox.get(timeout=min(max(remaining, 0.0), 0.05)))
                    continue
                except queue.Empty:
                    pass
                with self._lock:
                    peer_error = self._peer_error
                if isinstance(peer_error, ConnectionRefusedError):
                    raise SensorUnreachableError(
                        f"{self.name}: {self._where()} refused the RDT request ({peer_error}); "
                        "check the sensor's address and that its RDT interface is on"
                    )
                if time.monotonic() >= deadline:
                    reason = f" (last socket error: {peer_error})" if peer_error else ""
                    raise _NoRecordsInTime(
                        f"{self.name}: got {len(samples)} of {count} RDT records from "
                        f"{self._where()} within {timeout_s:g} s{reason}"
                    )
        finally:
            with self._lock:
                self._listeners.remove(inbox)
        with self._lock:
            self._raise_latched_fault()
        return samples

    def clear_fault(self) -> None:
        """Clear the latched status; a sensor that still reports it latches it again."""
        with self._lock:
            self._latched_status = 0

    @property
    def warning_status(self) -> int:
        """The warning word of the newest records (0 when they are healthy)."""
        with self._lock:
            return self._warning_status

    @property
    def stats(self) -> RdtStats:
        with self._lock:
            return RdtStats(
                received=self._received,
                lost=self._lost,
                out_of_order=self._out_of_order,
                duplicates=self._duplicates,
                malformed=self._malformed,
                start_requests=self._starts,
                warning_status=self._warning_status,
            )

    # -- internals -------------------------------------------------------------------

    def _where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

    def _require_started(self, what: str) -> None:
        if self._thread is None:
            raise AtiError(f"{self.name}: {what}() needs connect() first")

    def _load_calibration(self) -> AtiCalibration:
        cfg = self.config
        stated = cfg.configured_calibration()
        if cfg.calibration == "config":
            assert stated is not None  # the config's validator saw to it
            return stated
        try:
            found = read_sensor_calibration(cfg.host, cfg.http_port, cfg.http_timeout_s)
        except AtiError as exc:
            raise type(exc)(f"{self.name}: {exc}") from exc
        if stated is not None:
            self._check_agreement(stated, found)
        log.info("%s: calibration from %s: %s", self.name, found.source, found.describe())
        return found

    def _check_agreement(self, stated: AtiCalibration, found: AtiCalibration) -> None:
        for what, mine, theirs, unit_mine, unit_theirs in (
            ("force", stated.newtons_per_count, found.newtons_per_count,
             f"{stated.counts_per_force:g} counts per {stated.force_unit}",
             f"{found.counts_per_force:g} counts per {found.force_unit}"),
            ("torque", stated.newton_metres_per_count, found.newton_metres_per_count,
             f"{stated.counts_per_torque:g} counts per {stated.torque_unit}",
             f"{found.counts_per_torque:g} counts per {found.torque_unit}"),
        ):  # fmt: skip
            if not math.isclose(mine, theirs, rel_tol=1e-6):
                raise AtiCalibrationError(
                    f"{self.name}: the config says {unit_mine} but the sensor at "
                    f"{found.source} reports {unit_theirs} ({what}); remove the counts from "
                    "the config to use the sensor's, or fix the sensor's configuration"
                )

    def _start_streaming(self) -> None:
        cfg = self.config
        per_attempt = cfg.start_timeout_s / cfg.start_attempts
        for _ in range(cfg.start_attempts):
            with self._lock:
                # A start request restarts rdt_sequence at 1: a second one is a new stream.
                self._last_sequence = None
                self._starts += 1
            try:
                self._send(RdtCommand.START_REALTIME)
            except OSError as exc:  # a refusal (ICMP) from the previous request
                raise SensorUnreachableError(
                    f"{self.name}: {self._where()} refused the RDT request ({exc}); "
                    "check the sensor's address and that its RDT interface is on"
                ) from exc
            try:
                self.wait_for_records(1, per_attempt)
                return
            except _NoRecordsInTime:
                continue
        with self._lock:
            peer_error = self._peer_error
        reason = f"; last socket error: {peer_error}" if peer_error else ""
        raise SensorUnreachableError(
            f"{self.name}: got 0 of 1 RDT records from {self._where()} within "
            f"{cfg.start_timeout_s:g} s ({cfg.start_attempts} start requests{reason})"
        )

    def _raise_latched_fault(self) -> None:
        if self._latched_status:
            raise SensorFaultError(
                f"{self.name}: sensor at {self._where()} reported status "
                f"0x{self._latched_status:08X} ({describe_status(self._latched_status)}; "
                f"rdt_sequence {self._latched_sequence}); fix the cause, then clear_fault()",
                self._latched_status,
            )

    def _send(self, command: RdtCommand) -> None:
        assert self._socket is not None
        self._socket.send(encode_request(command))

    def _receive_loop(self) -> None:
        assert self._socket is not None
        sock = self._socket
        while self._running.is_set():
            try:
                data = sock.recv(RECORD.size + 1)
            except TimeoutError:
                continue
            except OSError as exc:
                # A refused port on loopback or a host unreachable comes back as ICMP;
                # keep listening, the sensor may come up, and let read() report it.
                with self._lock:
                    self._peer_error = exc
                continue
            self._accept(data, time.monotonic())

    def _accept(self, data: bytes, received_at: float) -> None:
        try:
            record = decode_record(data)
        except RdtProtocolError:
            with self._lock:
                self._malformed += 1
            return
        force, torque = self._scale
        c = record.counts
        wrench = Wrench(
            c[0] * force, c[1] * force, c[2] * force,
            c[3] * torque, c[4] * torque, c[5] * torque,
            received_at,
        )  # fmt: skip
        kind = classify_status(record.status)
        warned = cleared = 0
        with self._lock:
            self._received += 1
            self._peer_error = None
            if kind == "fault" and not self._latched_status:
                self._latched_status = record.status
                self._latched_sequence = record.rdt_sequence
            if kind == "warning" and record.status != self._warning_status:
                self._warning_status = warned = record.status
            elif kind == "healthy" and self._warning_status:
                cleared, self._warning_status = self._warning_status, 0
            self._count_sequence(record, wrench)
        if warned:
            log.warning(
                "%s: sensor at %s reports status 0x%08X (%s): a warning, the stream goes on",
                self.name, self._where(), warned, describe_status(warned),
            )  # fmt: skip
        if cleared:
            log.info("%s: status 0x%08X cleared", self.name, cleared)

    def _count_sequence(self, record: RdtRecord, wrench: Wrench) -> None:
        """Sequence accounting and delivery; called with the lock held."""
        if self._last_sequence is None:
            # A stream starts at rdt_sequence 1, so records lost before the first
            # one count too; a first record far along the range starts the count.
            step = record.rdt_sequence if 0 < record.rdt_sequence < _SEQUENCE_HALF else 1
        else:
            step = (record.rdt_sequence - self._last_sequence) % _SEQUENCE_MODULUS
        if step == 0:
            self._duplicates += 1
            return
        if step >= _SEQUENCE_HALF:
            # A late record fills a gap that was counted as lost when it was skipped.
            self._out_of_order += 1
            self._lost = max(self._lost - 1, 0)
            return
        self._lost += step - 1
        self._last_sequence = record.rdt_sequence
        self._latest = wrench
        for inbox in self._listeners:
            inbox.put(wrench)
