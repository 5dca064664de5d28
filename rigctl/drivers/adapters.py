"""Byte transports under the drivers.

A driver never touches pyvisa or pyserial directly: it talks to an
:class:`Adapter`, which moves bytes and maps every transport failure onto the
three exceptions acquisition code can act on:

* :class:`~rigctl.drivers.errors.InstrumentTimeout` – nothing (or only part of
  a reply) arrived within ``timeout_s``;
* :class:`~rigctl.drivers.errors.ConnectionLost` – the socket was reset or
  closed by the peer, the serial device vanished, or the resource cannot be
  opened;
* nothing else: pyvisa / pyserial exceptions never escape an adapter.

Two real adapters exist – :class:`VisaAdapter` (a ``pyvisa`` session through
the pure-Python ``@py`` backend, e.g. ``TCPIP0::127.0.0.1::5025::SOCKET``) and
:class:`SerialAdapter` (a ``serial.Serial`` port, e.g. ``/dev/ttyUSB0`` or the
``/dev/pts/N`` of a simulated instrument) – and two wrappers in
:mod:`rigctl.drivers.transcript` (recording and replay).

The adapter interface is deliberately small:

``open()``, ``close()``, ``is_open``
``write(data: bytes)``         – send bytes as given (the driver adds terminators)
``read_line() -> bytes``       – read up to and including ``read_termination``
``read_exact(n) -> bytes``     – read exactly ``n`` bytes (binary blocks)
``clear()``                    – discard pending input (resynchronise)
``timeout_s``                  – read timeout in seconds (settable)
"""

from __future__ import annotations

import abc
import errno
import socket
import threading
import time

from .errors import ConnectionLost, InstrumentTimeout


class Adapter(abc.ABC):
    """Abstract byte transport (see module docstring)."""

    #: "visa", "serial", "replay", ...
    kind = "abstract"

    def __init__(self, resource: str, *, timeout_s: float = 2.0,
                 read_termination: bytes = b"\n"):
        self.resource = str(resource)
        self._timeout_s = float(timeout_s)
        self.read_termination = bytes(read_termination)

    # -- configuration -------------------------------------------------
    @property
    def timeout_s(self) -> float:
        return self._timeout_s

    @timeout_s.setter
    def timeout_s(self, value: float) -> None:
        self._timeout_s = float(value)
        self._apply_timeout()

    def _apply_timeout(self) -> None:  # pragma: no cover - overridden
        pass

    def describe(self) -> dict:
        """Metadata for transcripts."""
        return {"adapter": type(self).__name__, "kind": self.kind,
                "resource": self.resource,
                "read_termination": self.read_termination.decode("latin-1")}

    # -- life cycle ------------------------------------------------------
    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    @property
    @abc.abstractmethod
    def is_open(self) -> bool: ...

    # -- I/O -----------------------------------------------------------
    @abc.abstractmethod
    def write(self, data: bytes) -> None: ...

    @abc.abstractmethod
    def read_line(self) -> bytes: ...

    @abc.abstractmethod
    def read_exact(self, n: int) -> bytes: ...

    @abc.abstractmethod
    def clear(self) -> None: ...

    def __enter__(self):
        if not self.is_open:
            self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return f"{type(self).__name__}({self.resource!r})"


# ---------------------------------------------------------------------------
# VISA
# ---------------------------------------------------------------------------

_rm_lock = threading.Lock()
_default_rm = None


def default_resource_manager():
    """One shared ``pyvisa.ResourceManager('@py')`` for the process."""
    global _default_rm
    with _rm_lock:
        if _default_rm is None:
            import pyvisa
            _default_rm = pyvisa.ResourceManager("@py")
        return _default_rm


class VisaAdapter(Adapter):
    """A pyvisa message-based session (``@py`` backend by default).

    ``read_termination`` is the byte that ends a reply line; writes are sent
    exactly as given.  Binary blocks are read with :meth:`read_exact`, which
    ignores the termination character.
    """

    kind = "visa"

    def __init__(self, resource: str, *, timeout_s: float = 2.0,
                 read_termination: bytes = b"\n", open_timeout_s: float = 2.0,
                 resource_manager=None, open: bool = True):
        super().__init__(resource, timeout_s=timeout_s, read_termination=read_termination)
        self.open_timeout_s = float(open_timeout_s)
        self._rm = resource_manager
        self._inst = None
        if open:
            self.open()

    # -- helpers -----------------------------------------------------------
    def _socket(self):
        """The pyvisa-py socket under a TCPIP SOCKET session, or None."""
        inst = self._inst
        if inst is None:
            return None
        try:
            return inst.visalib.sessions[inst.session].interface
        except Exception:
            return None

    def _peer_closed(self) -> bool:
        """True if the socket under the session is closed or reset by the peer."""
        sock = self._socket()
        if sock is None:
            return False
        try:
            data = sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True
        return data == b""

    def _lost(self, detail) -> ConnectionLost:
        return ConnectionLost(self.resource, str(detail))

    def _map(self, exc, what: str):
        """Translate a pyvisa/OS exception into a rig exception."""
        import pyvisa
        from pyvisa import constants
        if isinstance(exc, pyvisa.errors.VisaIOError):
            if exc.error_code == constants.StatusCode.error_timeout:
                if self._peer_closed():
                    return self._lost(f"peer closed the connection during {what}")
                return InstrumentTimeout(self.resource, self._timeout_s, what)
            return self._lost(f"{what}: {exc}")
        if isinstance(exc, pyvisa.errors.InvalidSession):
            return self._lost(f"{what}: session closed")
        return self._lost(f"{what}: {exc}")

    def _require(self):
        if self._inst is None:
            raise ConnectionLost(self.resource, "not open")
        return self._inst

    # -- life cycle ------------------------------------------------------
    def open(self) -> None:
        self.close()
        rm = self._rm or default_resource_manager()
        try:
            inst = rm.open_resource(
                self.resource,
                read_termination=self.read_termination.decode("latin-1"),
                write_termination="",
                timeout=max(1, int(round(self._timeout_s * 1000))),
                open_timeout=max(1, int(round(self.open_timeout_s * 1000))),
            )
        except Exception as exc:  # pyvisa raises plain Exception for refused sockets
            raise ConnectionLost(self.resource, f"cannot open: {exc}") from None
        self._inst = inst
        sock = self._socket()
        if sock is not None:
            err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                self.close()
                raise ConnectionLost(self.resource, f"cannot connect: {errno.errorcode.get(err, err)}")
            try:   # no Nagle delay between a command and the next query
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass

    def close(self) -> None:
        inst, self._inst = self._inst, None
        if inst is not None:
            try:
                inst.close()
            except Exception:
                pass

    @property
    def is_open(self) -> bool:
        return self._inst is not None

    def _apply_timeout(self) -> None:
        if self._inst is not None:
            self._inst.timeout = max(1, int(round(self._timeout_s * 1000)))

    # -- I/O -----------------------------------------------------------
    def write(self, data: bytes) -> None:
        inst = self._require()
        try:
            inst.write_raw(bytes(data))
        except Exception as exc:
            raise self._map(exc, "write") from None

    def read_line(self) -> bytes:
        inst = self._require()
        try:
            data = inst.read_raw()
        except Exception as exc:
            raise self._map(exc, "read") from None
        if not data.endswith(self.read_termination) and self._peer_closed():
            raise self._lost("peer closed the connection during read")
        return data

    def read_exact(self, n: int) -> bytes:
        inst = self._require()
        if n <= 0:
            return b""
        try:
            data = inst.read_bytes(int(n))
        except Exception as exc:
            raise self._map(exc, f"read of {n} bytes") from None
        return data

    def clear(self) -> None:
        inst = self._require()
        try:
            inst.clear()
        except Exception as exc:
            raise self._map(exc, "clear") from None


# ---------------------------------------------------------------------------
# Serial
# ---------------------------------------------------------------------------

class SerialAdapter(Adapter):
    """A ``serial.Serial`` port (8N1, no flow control unless given)."""

    kind = "serial"

    def __init__(self, port: str, *, baudrate: int = 115200, timeout_s: float = 1.0,
                 read_termination: bytes = b"\n", write_timeout_s: float | None = None,
                 open: bool = True, **serial_kwargs):
        super().__init__(port, timeout_s=timeout_s, read_termination=read_termination)
        self.baudrate = int(baudrate)
        self.write_timeout_s = timeout_s if write_timeout_s is None else write_timeout_s
        self.serial_kwargs = serial_kwargs
        self._ser = None
        if open:
            self.open()

    def describe(self) -> dict:
        d = super().describe()
        d["baudrate"] = self.baudrate
        return d

    def _lost(self, detail) -> ConnectionLost:
        return ConnectionLost(self.resource, str(detail))

    def _require(self):
        if self._ser is None:
            raise ConnectionLost(self.resource, "not open")
        return self._ser

    def open(self) -> None:
        import serial
        self.close()
        try:
            ser = serial.Serial(self.resource, baudrate=self.baudrate, timeout=self._timeout_s,
                                write_timeout=self.write_timeout_s, **self.serial_kwargs)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ConnectionLost(self.resource, f"cannot open: {exc}") from None
        self._ser = ser
        try:
            ser.reset_input_buffer()
        except Exception as exc:
            self.close()
            raise self._lost(exc) from None

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def _apply_timeout(self) -> None:
        if self._ser is not None:
            self._ser.timeout = self._timeout_s

    def write(self, data: bytes) -> None:
        import serial
        ser = self._require()
        try:
            ser.write(bytes(data))
        except serial.SerialTimeoutException:
            raise InstrumentTimeout(self.resource, self.write_timeout_s, "write") from None
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise self._lost(f"write: {exc}") from None

    def read_line(self) -> bytes:
        import serial
        ser = self._require()
        try:
            data = ser.read_until(self.read_termination)
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise self._lost(f"read: {exc}") from None
        if not data.endswith(self.read_termination):
            raise InstrumentTimeout(self.resource, self._timeout_s, "read", partial=data)
        return data

    def read_exact(self, n: int) -> bytes:
        import serial
        ser = self._require()
        if n <= 0:
            return b""
        try:
            data = ser.read(int(n))
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise self._lost(f"read: {exc}") from None
        if len(data) < n:
            raise InstrumentTimeout(self.resource, self._timeout_s, f"read of {n} bytes",
                                    partial=data)
        return data

    def clear(self) -> None:
        import serial
        ser = self._require()
        try:
            ser.reset_input_buffer()
            # bytes still in flight from a late reply
            deadline = time.monotonic() + 0.02
            while time.monotonic() < deadline:
                if ser.in_waiting:
                    ser.read(ser.in_waiting)
                    deadline = time.monotonic() + 0.02
                else:
                    time.sleep(0.002)
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            raise self._lost(f"clear: {exc}") from None
