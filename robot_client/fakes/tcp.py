"""The TCP side of the wire-level fakes: a listening socket, one thread per connection.

``robot_client.fakes.rc8`` (b-CAP) and ``robot_client.fakes.gripper`` (Modbus) each own a
``LoopbackServer`` and give it the function that serves one connection.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable
from typing import Any

_ACCEPT_POLL_S = 0.05  # how often the accepting thread looks whether it is stopped


class LoopbackServer:
    """Listens on ``host:port`` (port 0: a free one) and serves each connection on a thread.

    ``configure`` sets up each accepted socket before ``serve`` runs on it; the connection
    is closed when ``serve`` returns. ``stop`` closes the open connections first, so that
    a thread blocked in a read returns, then waits up to ``join_timeout_s`` for each
    thread and closes the listening socket.
    """

    def __init__(
        self,
        what: str,
        serve: Callable[[socket.socket], None],
        *,
        configure: Callable[[socket.socket], None] | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        join_timeout_s: float = 2.0,
    ) -> None:
        self.what = what
        self.host, self.requested_port = host, port
        self._serve = serve
        self._configure = configure
        self._join_timeout_s = join_timeout_s
        self._server: socket.socket | None = None
        self._running = threading.Event()
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._connections: list[socket.socket] = []

    @property
    def port(self) -> int:
        """The port it listens on."""
        if self._server is None:
            raise RuntimeError(f"the {self.what} is not started")
        port: int = self._server.getsockname()[1]
        return port

    @property
    def running(self) -> bool:
        """Between ``start`` and ``stop``: the serving loops run while this is true."""
        return self._running.is_set()

    def start(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            server.bind((self.host, self.requested_port))
        except OSError as exc:
            server.close()
            raise OSError(
                f"the {self.what} did not start on {self.host}:{self.requested_port}: {exc}"
            ) from exc
        server.listen()
        server.settimeout(_ACCEPT_POLL_S)
        self._server = server
        self._running.set()
        self.spawn(self._accept_loop)

    def stop(self) -> None:
        self._running.clear()
        with self._lock:
            for connection in self._connections:
                _close(connection)
            self._connections.clear()
        for thread in self._threads:
            thread.join(timeout=self._join_timeout_s)
        if self._server is not None:
            self._server.close()

    def spawn(self, target: Callable[..., Any], *args: Any) -> None:
        """Run ``target(*args)`` on a daemon thread that ``stop`` waits for."""
        thread = threading.Thread(target=target, args=args, daemon=True, name=self.what)
        self._threads.append(thread)
        thread.start()

    def _accept_loop(self) -> None:
        assert self._server is not None
        while self._running.is_set():
            try:
                connection, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if self._configure is not None:
                self._configure(connection)
            with self._lock:
                self._connections.append(connection)
            self.spawn(self._serve_one, connection)

    def _serve_one(self, connection: socket.socket) -> None:
        try:
            self._serve(connection)
        finally:
            with self._lock:
                if connection in self._connections:
                    self._connections.remove(connection)
            _close(connection)


def _close(connection: socket.socket) -> None:
    with contextlib.suppress(OSError):
        connection.shutdown(socket.SHUT_RDWR)
    connection.close()
