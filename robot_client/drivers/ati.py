"""ATI force/torque sensor over RDT (Raw Data Transfer, UDP port 49152).

The cell's wrist sensors (ATI Axia80-M8, paper Sec. V-A) stream their readings over
RDT: the client sends 8-byte requests ``>HHI`` (header 0x1234, command, sample count)
and the sensor answers with 36-byte big-endian records (rdt_sequence, ft_sequence,
status, then Fx Fy Fz Tx Ty Tz as int32 counts). :class:`AtiRdtSensor` keeps a
receiver thread on the socket, converts counts to N and N·m with the calibration's
counts per force and counts per torque, accounts for lost and out-of-order records
from ``rdt_sequence``, latches a non-zero status word until it is cleared, and refuses
to return a sample that is older than the stale-data limit: stretching stops on 0.8 N
(Sec. V-A-1), so a silent sensor must never look like a slack garment.
"""

from __future__ import annotations

import contextlib
import queue
import socket
import struct
import threading
import time
from dataclasses import dataclass
from enum import IntEnum

from pydantic import BaseModel, ConfigDict, Field

from robot_client.devices import Wrench

RDT_HEADER = 0x1234
RDT_DEFAULT_PORT = 49152
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")
# rdt_sequence is a u32 that rolls over to 0; a jump of less than half the range is
# a forward step, anything else is a record that arrived after a later one.
_SEQUENCE_MODULUS = 1 << 32
_SEQUENCE_HALF = 1 << 31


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
    """Nothing answered the start request in time, or the peer refused it."""


class StaleSensorError(AtiError):
    """The newest sample is older than the configured limit."""


class SensorFaultError(AtiError):
    """The sensor reported a non-zero status word; it stays latched until cleared."""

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


class AtiSensorConfig(BaseModel):
    """One ATI sensor reached over RDT.

    The counts per unit default to 1,000,000 counts per N and per N·m, the figure the
    Ethernet Axia manual (ATI document 9610-05, covering the Axia80-M8) gives for its
    calibrations; read the real ones off the sensor's configuration page and set them here.
    """

    model_config = ConfigDict(extra="forbid")

    name: str = "ft"
    host: str
    port: int = Field(RDT_DEFAULT_PORT, ge=1, le=65535)
    counts_per_force: float = Field(1_000_000.0, gt=0, description="Counts per newton")
    counts_per_torque: float = Field(1_000_000.0, gt=0, description="Counts per newton-metre")
    stale_after_s: float = Field(
        0.1, gt=0, description="read() raises when the newest sample is older than this"
    )
    start_timeout_s: float = Field(1.0, gt=0, description="Wait this long for the first record")
    bias_settle_records: int = Field(
        3, ge=1, description="Records to wait for after a bias, so that read() sees it applied"
    )


@dataclass(frozen=True)
class RdtStats:
    """Stream accounting since the last connect()."""

    received: int  # well-formed records
    lost: int  # rdt_sequence gaps not filled by late records
    out_of_order: int  # records older than one already received
    duplicates: int
    malformed: int  # datagrams that were not 36-byte records


class AtiRdtSensor:
    """An ATI F/T sensor streaming over RDT; implements ``ForceTorqueSensor``."""

    def __init__(self, config: AtiSensorConfig) -> None:
        self.config = config
        self.name = config.name
        self._lock = threading.Lock()
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._listeners: list[queue.SimpleQueue[Wrench]] = []
        self._reset_stream_state()

    def _reset_stream_state(self) -> None:
        self._latest: Wrench | None = None
        self._last_sequence: int | None = None
        self._received = 0
        self._lost = 0
        self._out_of_order = 0
        self._duplicates = 0
        self._malformed = 0
        self._latched_status = 0
        self._latched_sequence = 0
        self._peer_error: OSError | None = None

    # -- lifecycle -------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._thread is not None

    def connect(self) -> None:
        """Open the socket, ask for realtime streaming and wait for the first record."""
        if self._thread is not None:
            return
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
            self._send(RdtCommand.START_REALTIME)
            self.wait_for_records(1, self.config.start_timeout_s)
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

        Raises :class:`SensorFaultError` while a non-zero status word is latched and
        :class:`StaleSensorError` when no record arrived within ``stale_after_s``.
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
                    raise SensorUnreachableError(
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
    def stats(self) -> RdtStats:
        with self._lock:
            return RdtStats(
                received=self._received,
                lost=self._lost,
                out_of_order=self._out_of_order,
                duplicates=self._duplicates,
                malformed=self._malformed,
            )

    # -- internals -------------------------------------------------------------------

    def _where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

    def _require_started(self, what: str) -> None:
        if self._thread is None:
            raise AtiError(f"{self.name}: {what}() needs connect() first")

    def _raise_latched_fault(self) -> None:
        if self._latched_status:
            raise SensorFaultError(
                f"{self.name}: sensor at {self._where()} reported status "
                f"0x{self._latched_status:08X} (rdt_sequence {self._latched_sequence}); "
                "fix the cause, then clear_fault()",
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
        cpf, cpt = self.config.counts_per_force, self.config.counts_per_torque
        c = record.counts
        wrench = Wrench(
            c[0] / cpf, c[1] / cpf, c[2] / cpf, c[3] / cpt, c[4] / cpt, c[5] / cpt, received_at
        )
        with self._lock:
            self._received += 1
            self._peer_error = None
            if record.status and not self._latched_status:
                self._latched_status = record.status
                self._latched_sequence = record.rdt_sequence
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
