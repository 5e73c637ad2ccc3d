"""A fake ATI sensor that speaks RDT on a loopback UDP socket and serves its calibration.

It answers the same 8-byte requests as a real Ethernet Axia (start realtime streaming,
stop, set software bias) and streams 36-byte records at a configurable rate to the last
client that asked, as the real sensor serves one client at a time. Like the real sensor
it serves its configuration page, ``netftapi2.xml``, over HTTP (on the same port number
as its RDT port, over TCP, unless told otherwise): the counts per force and torque unit
and the units it is configured for (``N``/``Nm`` by default; ``lbf``/``lbf-in`` and the
other spellings of the manual), so a driver has to convert its counts to N and N·m.

Tests inject what a real network and sensor do to a driver: lost records, records out of
order, a status word, a stream that stops, a malformed datagram, lost start requests, a
configured unit the driver must refuse, and a configurable wrench.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections.abc import Iterable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit
from xml.sax.saxutils import escape

from robot_client.devices import Wrench
from robot_client.drivers.ati import (
    RdtCommand,
    RdtProtocolError,
    RdtRecord,
    decode_request,
    encode_record,
)

# The fake's own unit table, derived from the definitions (1 lb = 0.45359237 kg,
# g0 = 9.80665 m/s², 1 in = 0.0254 m), not copied from the driver's: a wrong factor there
# shows as a wrong reading in the tests. A spelling it does not know streams raw counts.
_G0 = 9.80665
_LBF = 0.45359237 * _G0
_FORCE = {"N": 1.0, "kN": 1e3, "lbf": _LBF, "klbf": 1e3 * _LBF, "kgf": _G0, "gf": _G0 / 1e3}
_TORQUE = {
    "Nm": 1.0, "N-m": 1.0, "Nmm": 1e-3, "N-mm": 1e-3, "kN-m": 1e3,
    "lbf-in": _LBF * 0.0254, "lbf-ft": _LBF * 0.3048, "kg-cm": _G0 / 100, "kgf-cm": _G0 / 100,
}  # fmt: skip


def _as_counts(values: Iterable[float]) -> tuple[int, int, int, int, int, int]:
    """Fx Fy Fz Tx Ty Tz rounded to counts."""
    fx, fy, fz, tx, ty, tz = (round(value) for value in values)
    return fx, fy, fz, tx, ty, tz


class FakeRdtSensor:
    """An RDT peer in its own thread; use as a context manager or start()/close().

    ``counts_per_force`` and ``counts_per_torque`` are counts per ``force_unit`` and
    ``torque_unit``; the wrench it is given is in N and N·m whatever the units.
    """

    def __init__(
        self,
        wrench: Wrench | None = None,
        *,
        counts_per_force: float = 1_000_000.0,
        counts_per_torque: float = 1_000_000.0,
        force_unit: str = "N",
        torque_unit: str = "Nm",
        rate_hz: float = 500.0,
        host: str = "127.0.0.1",
        port: int = 0,
        http_port: int | None = None,
        serve_http: bool = True,
        active_config: int = 0,
        first_rdt_sequence: int = 1,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if not 0 <= active_config <= 15:
            raise ValueError(f"active_config is 0..15, got {active_config}")
        self.counts_per_force = counts_per_force
        self.counts_per_torque = counts_per_torque
        self.force_unit = force_unit
        self.torque_unit = torque_unit
        self.active_config = active_config
        self.period_s = 1.0 / rate_hz
        # A real stream starts at 1; a later start shows a driver the u32 rollover.
        self.first_rdt_sequence = first_rdt_sequence % (1 << 32)
        self._lock = threading.Lock()
        self._wrench = wrench or Wrench(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._bias = (0, 0, 0, 0, 0, 0)
        self._status = 0
        self._drop: set[int] = set()
        self._delay: set[int] = set()
        self._held: list[RdtRecord] = []
        self._halted = False
        self._ignore_starts = 0
        self._client: tuple[str, int] | None = None
        self._streaming = False
        self._remaining = 0  # records left in a finite request; 0 streams until stopped
        self._rdt_sequence = 0
        self._ft_sequence = 0
        self.requests: list[tuple[int, int]] = []  # (command, sample_count) as received
        self.pages: list[str] = []  # the HTTP paths asked for
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._http: ThreadingHTTPServer | None = None
        try:
            self._bind(host, port, http_port if serve_http else None, serve_http)
        except BaseException:
            self._socket.close()
            raise
        self._socket.setblocking(False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="fake-rdt", daemon=True)
        self._http_thread: threading.Thread | None = None

    def _bind(self, host: str, port: int, http_port: int | None, serve_http: bool) -> None:
        # The web server takes the RDT port's number over TCP unless told otherwise; with an
        # ephemeral RDT port, try again until that number is free over TCP too.
        for _ in range(50):
            self._socket.bind((host, port))
            if not serve_http:
                return
            try:
                self._http = ThreadingHTTPServer(
                    (host, http_port if http_port is not None else self._socket.getsockname()[1]),
                    self._handler(),
                )
                self._http.daemon_threads = True
                return
            except OSError:
                if port != 0 or http_port is not None:
                    raise
                self._socket.close()
                self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raise OSError("no port number free over both UDP and TCP")

    @property
    def address(self) -> tuple[str, int]:
        """Where RDT is served (UDP)."""
        return self._socket.getsockname()

    @property
    def http_address(self) -> tuple[str, int]:
        """Where the configuration page is served (TCP)."""
        if self._http is None:
            raise RuntimeError("this fake serves no configuration page (serve_http=False)")
        host, port = self._http.server_address[:2]
        return str(host), int(port)

    def start(self) -> FakeRdtSensor:
        self._thread.start()
        if self._http is not None:
            self._http_thread = threading.Thread(
                target=self._http.serve_forever, kwargs={"poll_interval": 0.05},
                name="fake-rdt-http", daemon=True,
            )  # fmt: skip
            self._http_thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self._socket.close()
        if self._http is not None:
            if self._http_thread is not None:
                self._http.shutdown()
                self._http_thread.join()
            self._http.server_close()

    def __enter__(self) -> FakeRdtSensor:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- what the tests inject -------------------------------------------------------

    def set_wrench(self, wrench: Wrench) -> None:
        """The load on the sensor, in N and N·m, before the software bias."""
        with self._lock:
            self._wrench = wrench

    def set_status(self, status: int) -> None:
        """The status word every following record carries (0 is healthy)."""
        with self._lock:
            self._status = status

    def drop(self, rdt_sequences: Iterable[int]) -> None:
        """Never send the records with these sequence numbers."""
        with self._lock:
            self._drop.update(rdt_sequences)

    def delay(self, rdt_sequences: Iterable[int]) -> None:
        """Send each of these records right after the one that follows it."""
        with self._lock:
            self._delay.update(rdt_sequences)

    def halt_stream(self, halted: bool = True) -> None:
        """Stop (or resume) sending records while still answering requests."""
        with self._lock:
            self._halted = halted

    def lose_start_requests(self, count: int) -> None:
        """Ignore the next ``count`` start requests, as if the network lost them."""
        with self._lock:
            self._ignore_starts = count

    def send_raw(self, data: bytes) -> None:
        """Send arbitrary bytes to the current client (a malformed datagram)."""
        with self._lock:
            client = self._client
        if client is None:
            raise RuntimeError("no client has sent a request yet")
        self._socket.sendto(data, client)

    # -- the configuration page -----------------------------------------------------

    def config_page(self, index: int | None = None) -> str:
        """``netftapi2.xml`` for configuration ``index`` (the active one when None).

        Configurations other than the active one read 1,000,000 counts per N and N·m, so
        a driver that reads configuration 0 instead of the selected one reads wrong."""
        index = self.active_config if index is None else index
        if index == self.active_config:
            cpf, cpt = self.counts_per_force, self.counts_per_torque
            fu, tu = self.force_unit, self.torque_unit
        else:
            cpf, cpt, fu, tu = 1_000_000.0, 1_000_000.0, "N", "Nm"
        fields = {
            "prodname": "Ethernet Axia (fake)",
            "setserial": "FT00000",
            "runstat": f"0x{self._status:08X}",
            "setcfgsel": str(self.active_config),
            "cfgnam": f"config {index}",
            "cfgcalsel": "0",
            "cfgcpf": f"{cpf:g}",
            "cfgcpt": f"{cpt:g}",
            "scfgfu": fu,
            "scfgtu": tu,
            "comrdtrate": f"{1.0 / self.period_s:g}",
        }
        body = "".join(f"<{tag}>{escape(value)}</{tag}>" for tag, value in fields.items())
        return f'<?xml version="1.0" encoding="utf-8"?>\n<netft>{body}</netft>\n'

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                url = urlsplit(self.path)
                fake.pages.append(self.path)
                if url.path != "/netftapi2.xml":
                    self.send_error(404)
                    return
                raw = parse_qs(url.query).get("index", [None])[0]
                if raw is not None and not (raw.isdigit() and int(raw) <= 15):
                    self.send_error(400)
                    return
                body = fake.config_page(None if raw is None else int(raw)).encode()
                self.send_response(200)
                self.send_header("Content-Type", "text/xml")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: object) -> None:  # quiet, like a sensor
                pass

        return Handler

    # -- the peer --------------------------------------------------------------------

    def _counts(self) -> tuple[int, int, int, int, int, int]:
        w = self._wrench
        cpf = self.counts_per_force / _FORCE.get(self.force_unit, 1.0)  # counts per N
        cpt = self.counts_per_torque / _TORQUE.get(self.torque_unit, 1.0)  # counts per N·m
        raw = (w.fx * cpf, w.fy * cpf, w.fz * cpf, w.tx * cpt, w.ty * cpt, w.tz * cpt)
        return _as_counts(raw)

    def _handle_request(self, data: bytes, client: tuple[str, int]) -> None:
        try:
            command, sample_count = decode_request(data)
        except RdtProtocolError:
            return  # the real sensor ignores what it cannot parse
        with self._lock:
            self.requests.append((command, sample_count))
            if command == RdtCommand.START_REALTIME and self._ignore_starts:
                self._ignore_starts -= 1
                return
            self._client = client
            if command == RdtCommand.START_REALTIME:
                self._streaming = True
                self._remaining = sample_count
                self._rdt_sequence = (self.first_rdt_sequence - 1) % (1 << 32)
                self._held.clear()
            elif command == RdtCommand.STOP:
                self._streaming = False
            elif command == RdtCommand.SET_SOFTWARE_BIAS:
                self._bias = self._counts()

    def _next_datagrams(self) -> list[bytes]:
        """The datagrams due at this tick, after loss and reordering."""
        with self._lock:
            self._ft_sequence = (self._ft_sequence + 1) % (1 << 32)
            if not self._streaming or self._halted:
                return []
            self._rdt_sequence = (self._rdt_sequence + 1) % (1 << 32)
            counts = _as_counts(c - b for c, b in zip(self._counts(), self._bias, strict=True))
            record = RdtRecord(self._rdt_sequence, self._ft_sequence, self._status, counts)
            if self._remaining:
                self._remaining -= 1
                self._streaming = self._remaining > 0
            if record.rdt_sequence in self._drop:
                return []
            if record.rdt_sequence in self._delay:
                self._held.append(record)
                return []
            out = [record, *self._held]
            self._held.clear()
        return [encode_record(r) for r in out]

    def _serve(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            timeout = max(next_tick - time.monotonic(), 0.0)
            readable, _, _ = select.select([self._socket], [], [], timeout)
            if readable:
                with contextlib.suppress(BlockingIOError, ConnectionError):
                    data, client = self._socket.recvfrom(64)
                    self._handle_request(data, client)
                continue
            # After a long stall (a busy CPU), resume the rate instead of bursting to catch up.
            next_tick = max(next_tick + self.period_s, time.monotonic() - self.period_s)
            with self._lock:
                peer = self._client
            datagrams = self._next_datagrams()
            if peer is None:  # nothing streams before a request names the client
                continue
            for datagram in datagrams:
                # The client may have closed its socket: like a real sensor, keep going.
                with contextlib.suppress(OSError):
                    self._socket.sendto(datagram, peer)
