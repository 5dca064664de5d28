"""Transports of the simulated instruments: TCP sockets and pseudo-terminals.

* :class:`ScpiTcpServer` serves one SCPI device on ``127.0.0.1`` (loopback
  only; port 0 lets the OS pick) with a threaded ``socketserver``; its
  :attr:`~ScpiTcpServer.resource` is the VISA resource string
  ``TCPIP0::127.0.0.1::<port>::SOCKET`` that pyvisa-py opens.  Program
  messages end with LF; replies end with LF.
* :class:`PtySerialServer` serves one line protocol on a pseudo-terminal
  (``os.openpty``, raw mode); an unchanged ``serial.Serial`` opens its
  :attr:`~PtySerialServer.port` (``/dev/pts/N``).

Both apply the instrument's :class:`~rigctl.sim.faults.FaultPlan` to every
message (no reply, dropped connection, garbled reply) and shut down cleanly:
``stop()`` closes every connection and joins every thread it started.
"""

from __future__ import annotations

import errno
import logging
import os
import select
import socket
import socketserver
import struct
import threading
import time
import tty

from .faults import Action, FaultPlan, garble_line, garble_reply
from .serial_protocol import LineProtocol

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"


def _abort(sock: socket.socket, mode: str = "reset") -> None:
    """Drop a TCP connection: RST (SO_LINGER 0) or an orderly FIN."""
    try:
        if mode == "reset":
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        else:
            sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass


class _Handler(socketserver.BaseRequestHandler):
    server: "_TcpServer"

    def handle(self):
        owner: ScpiTcpServer = self.server.owner
        sock: socket.socket = self.request
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        owner._register(sock)
        conn = owner.faults.new_connection()
        buf = bytearray()
        discarding = False
        try:
            while not owner._stopping.is_set():
                try:
                    r, _, _ = select.select([sock], [], [], 0.1)
                except (OSError, ValueError):
                    return
                if not r:
                    continue
                try:
                    data = sock.recv(65536)
                except OSError:
                    return
                if not data:
                    return
                buf += data
                while True:
                    i = buf.find(b"\n")
                    if i < 0:
                        break
                    line = bytes(buf[:i])
                    del buf[: i + 1]
                    if discarding:
                        discarding = False
                        continue
                    if not owner._process(sock, line, conn):
                        return
                if len(buf) > owner.device.MAX_MESSAGE:
                    owner.device.push_error(-363, "message too long")
                    buf.clear()
                    discarding = True
        finally:
            owner._unregister(sock)


class _TcpServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    block_on_close = True

    def __init__(self, addr, owner):
        self.owner = owner
        super().__init__(addr, _Handler)

    def handle_error(self, request, client_address):  # pragma: no cover - logged only
        log.exception("simulated %s: error serving %s", self.owner.name, client_address)


class ScpiTcpServer:
    """One SCPI device on a loopback TCP port (see module docstring)."""

    def __init__(self, name: str, device, faults: FaultPlan | None = None,
                 host: str = LOOPBACK, port: int = 0):
        if host not in (LOOPBACK, "localhost", "::1"):
            raise ValueError("simulated instruments listen on loopback only")
        self.name = name
        self.device = device
        self.faults = faults or FaultPlan(name, normalize=device.canonical)
        self.host = LOOPBACK if host == "localhost" else host
        self.requested_port = int(port)
        self._server: _TcpServer | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._conns: set[socket.socket] = set()
        self._conns_lock = threading.Lock()
        self.connections_served = 0

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError(f"{self.name} server not started")
        return self._server.server_address[1]

    @property
    def resource(self) -> str:
        return f"TCPIP0::{self.host}::{self.port}::SOCKET"

    def start(self) -> "ScpiTcpServer":
        self._stopping.clear()
        self._server = _TcpServer((self.host, self.requested_port), self)
        self._thread = threading.Thread(target=self._server.serve_forever,
                                        kwargs={"poll_interval": 0.05},
                                        name=f"sim-{self.name}-tcp", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._server is not None:
            self._server.shutdown()
            with self._conns_lock:
                conns = list(self._conns)
            for s in conns:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
            self._server.server_close()     # joins the handler threads
            self._server = None
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None

    def drop_connections(self, mode: str = "reset") -> None:
        """Drop every open connection now (fault injection from tests)."""
        with self._conns_lock:
            conns = list(self._conns)
        for s in conns:
            _abort(s, mode)

    # -- per message -------------------------------------------------------
    def _register(self, sock):
        with self._conns_lock:
            self._conns.add(sock)
            self.connections_served += 1

    def _unregister(self, sock):
        with self._conns_lock:
            self._conns.discard(sock)

    def _process(self, sock: socket.socket, line: bytes, conn: int | None = None) -> bool:
        """Handle one message; False when the connection must end."""
        line = line.rstrip(b"\r")
        act: Action = self.faults.on_message(self.device.canonical_headers(line), conn)
        if act.drop:
            log.info("simulated %s: dropping the connection (fault)", self.name)
            _abort(sock, self.faults.faults.drop_mode)
            return False
        if act.no_reply:
            return True
        reply = self.device.handle_message(line)
        if reply:
            if act.garble:
                reply = garble_reply(reply, b"\n")
            try:
                sock.sendall(reply)
            except OSError:
                return False
        return True


class PtySerialServer:
    """One line protocol on a pseudo-terminal (see module docstring)."""

    def __init__(self, name: str, protocol: LineProtocol, faults: FaultPlan | None = None):
        self.name = name
        self.protocol = protocol
        self.faults = faults or FaultPlan(name, normalize=protocol.canonical)
        self._master: int | None = None
        self._slave: int | None = None
        self._port: str | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._wake_r: int | None = None
        self._wake_w: int | None = None
        self._fd_lock = threading.Lock()
        self.hangups = 0

    @property
    def port(self) -> str:
        if self._port is None:
            raise RuntimeError(f"{self.name} server not started")
        return self._port

    resource = port

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._port = os.ttyname(slave)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def start(self) -> "PtySerialServer":
        self._stopping.clear()
        self._wake_r, self._wake_w = os.pipe()
        self._open_pty()
        self._thread = threading.Thread(target=self._run, name=f"sim-{self.name}-pty",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._wake_w is not None:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        with self._fd_lock:
            self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            if fd is not None:
                os.close(fd)
        self._wake_r = self._wake_w = None

    def hang_up(self) -> None:
        """Drop the line: the client sees an I/O error; a new pty replaces it."""
        with self._fd_lock:
            old = (self._master, self._slave)
            self._open_pty()          # publish the new port before the client can notice
            for fd in old:
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self.hangups += 1
        log.info("simulated %s: line dropped, now on %s", self.name, self._port)

    def _write(self, fd: int, data: bytes) -> None:
        deadline = time.monotonic() + 1.0
        view = memoryview(data)
        while view and time.monotonic() < deadline:
            try:
                n = os.write(fd, view)
                view = view[n:]
            except BlockingIOError:
                select.select([], [fd], [], 0.05)

    def _run(self) -> None:
        framer = self.protocol.framer()
        term = self.protocol.terminator
        while not self._stopping.is_set():
            with self._fd_lock:
                master = self._master
            if master is None:
                time.sleep(0.01)
                continue
            wake = self._wake_r
            watch = [master] if wake is None else [master, wake]
            try:
                r, _, _ = select.select(watch, [], [], 0.1)
            except (OSError, ValueError):
                continue          # fd replaced by hang_up
            if (wake is not None and wake in r) or master not in r:
                continue
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    time.sleep(0.01)
                    continue
                raise
            for line in framer.feed(data):
                name = self.protocol.canonical(line) if isinstance(line, bytes) else None
                act = self.faults.on_message([name] if name else [])
                if act.drop:
                    self.hang_up()
                    framer = self.protocol.framer()
                    break
                if act.no_reply:
                    continue
                reply = self.protocol.handle_line(line)
                if act.garble:
                    reply = garble_line(reply, term)
                with self._fd_lock:
                    fd = self._master
                if fd is not None:
                    try:
                        self._write(fd, reply)
                    except OSError:
                        pass
