"""The hardware protocol over line-delimited JSON, on standard input/output or a TCP socket.

One request per line, one reply per line (``docs/driver-protocol.md``)::

    → {"id": 7, "op": "move_legs", "path": [[0.0, 1.2, …], …], "feed_rate": 100.0}
    ← {"id": 7, "ok": true, "result": {"settled": true, "duration": 1.21, "encoders": […], "message": "settled"}}
    ← {"id": 8, "ok": false, "error": {"name": "MoveRefused", "message": "leg 3 target 151 mm is beyond …"}}

:class:`JsonMachine` is the procedure's side (a :class:`calib.acquisition.hardware.Machine`);
:func:`serve` puts any Machine — the virtual PMC, or a driver for a real
controller — behind the protocol. Floats travel as JSON numbers, which Python
writes with ``repr`` precision, so a run through the protocol reproduces the
direct run's measurements bit for bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import itertools
import json
import logging
import queue
import socket
import subprocess
import threading
from collections.abc import Sequence
from subprocess import PIPE
from typing import IO, Any

import numpy as np

from calib.acquisition.hardware import (
    DEFAULT_FEED_RATE,
    HardwareError,
    IndicatorReadings,
    Machine,
    MoveRefused,
    MoveResult,
    SetupMachine,
)
from calib.acquisition.hardware import ConnectionLost as _Lost

logger = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
#: Default TCP address of ``hexcal serve-virtual`` (loopback only).
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 7411
#: Seconds a request may take before the client gives up (a 200 mm move takes ~2 s).
DEFAULT_TIMEOUT = 120.0


class ProtocolError(HardwareError):
    """A reply that breaks the protocol, or an error the other side reported (``name`` says which)."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f"{name}: {message}")
        self.name = name


class ConnectionLost(ProtocolError, _Lost):
    """The driver went away (fatal: the procedure stops, keeping its rows)."""

    def __init__(self, message: str) -> None:
        super().__init__("ConnectionLost", message)


# ---------------------------------------------------------------------- client
class _LineReader:
    """Lines of a stream, read by a daemon thread; :meth:`readline` waits at most ``timeout`` s."""

    def __init__(self, stream: IO[str], timeout: float) -> None:
        self.timeout = timeout
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, args=(stream,), name="hexcal-driver-reader", daemon=True).start()

    def _pump(self, stream: IO[str]) -> None:
        with contextlib.suppress(OSError, ValueError):  # closed under us
            for line in stream:
                self._lines.put(line)
        self._lines.put("")  # end of input

    def readline(self) -> str:
        try:
            line = self._lines.get(timeout=self.timeout)
        except queue.Empty:
            raise TimeoutError from None
        if not line:
            self._lines.put("")  # every later read sees the end too
        return line


class JsonMachine(contextlib.AbstractContextManager):
    """A :class:`calib.acquisition.hardware.Machine` on the far side of the JSON protocol.

    Parameters
    ----------
    reader, writer : text streams
        Lines from and to the server.
    close : callable, optional
        Releases the connection.
    """

    def __init__(self, reader: IO[str], writer: IO[str], close=None, description: str = "driver") -> None:
        self._reader, self._writer, self._close = reader, writer, close
        self._ids = itertools.count(1)  # each request's id
        self.description = description
        hello = self._call("hello", version=PROTOCOL_VERSION)
        if (version := hello.get("version")) != PROTOCOL_VERSION:
            raise ProtocolError("VersionMismatch", f"the driver speaks version {version}, we speak {PROTOCOL_VERSION}")
        self.server = hello.get("machine", "unknown")

    @classmethod
    def connect(
        cls, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, timeout: float = DEFAULT_TIMEOUT
    ) -> JsonMachine:
        """Connect to a driver listening on TCP ``host:port``."""
        try:
            sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as error:
            raise ConnectionLost(f"cannot connect to {host}:{port} ({error})") from None
        stream = sock.makefile("rw", encoding="utf-8", newline="\n")

        def close() -> None:
            stream.close()
            sock.close()

        return cls(stream, stream, close, description=f"tcp://{host}:{port}")

    @classmethod
    def spawn(cls, command: Sequence[str], timeout: float = DEFAULT_TIMEOUT) -> JsonMachine:
        """Start a driver program and talk to it over its standard input and output.

        Its replies are read by a thread, so that a driver that stops answering
        (hung, or its output held open by a child) is a timeout, not a wait forever.
        """
        try:
            process = subprocess.Popen(list(command), stdin=PIPE, stdout=PIPE, text=True, bufsize=1)
        except OSError as error:
            raise ConnectionLost(f"cannot start the driver {' '.join(command)!r} ({error})") from None

        def close() -> None:
            for stream in (process.stdin, process.stdout):
                with contextlib.suppress(OSError):
                    stream.close()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:  # a driver that does not end when its input does
                process.kill()
                process.wait(timeout=30)

        return cls(_LineReader(process.stdout, timeout), process.stdin, close, description=" ".join(command))

    def _call(self, op: str, **arguments: Any) -> dict[str, Any]:
        request = {"id": next(self._ids), "op": op, **arguments}
        try:
            self._writer.write(json.dumps(request) + "\n")
            self._writer.flush()
            line = self._reader.readline()
        except TimeoutError:
            raise ProtocolError("Timeout", f"no reply to {op} from {self.description}") from None
        except (OSError, ValueError) as error:
            raise ConnectionLost(f"{self.description}: {error}") from None
        if not line:
            raise ConnectionLost(f"{self.description} closed the connection during {op}")
        try:
            reply = json.loads(line)
        except json.JSONDecodeError:
            raise ProtocolError("MalformedReply", f"not JSON: {line[:200]!r}") from None
        if reply.get("id") != request["id"]:
            raise ProtocolError("MalformedReply", f"reply id {reply.get('id')} for request {request['id']}")
        if not reply.get("ok"):
            error = reply.get("error") or {}
            name, message = error.get("name", "HardwareError"), error.get("message", "")
            raise MoveRefused(message) if name == "MoveRefused" else ProtocolError(name, message)
        return reply.get("result") or {}

    # -- the hardware protocol
    def set_table(self, height: float, centre: tuple[float, float] | None = None) -> None:
        self._call("set_table", height=float(height), centre=None if centre is None else [float(c) for c in centre])

    def mount_indicators(self, mount: str) -> None:
        self._call("mount_indicators", mount=mount)

    def place_reference(self, name: str, level: float = 0.0) -> None:
        self._call("place_reference", name=str(name), level=float(level))

    def move_legs(self, path: np.ndarray, feed_rate: float = DEFAULT_FEED_RATE) -> MoveResult:
        path = np.atleast_2d(np.asarray(path, dtype=float))
        result = self._call("move_legs", path=path.tolist(), feed_rate=float(feed_rate))
        settled, duration = bool(result["settled"]), float(result["duration"])
        return MoveResult(settled, duration, np.array(result["encoders"]), str(result.get("message", "")))

    def read_encoders(self) -> np.ndarray:
        return np.array(self._call("read_encoders")["encoders"], dtype=float)

    def read_indicators(self) -> IndicatorReadings:
        result = self._call("read_indicators")
        return IndicatorReadings(np.array(result["values"], dtype=float), np.array(result["in_travel"], dtype=bool))

    def log_event(self, text: str, level: str = "INFO") -> None:
        self._call("log_event", text=str(text), level=str(level))

    def clock(self) -> None:
        """None: the protocol's replies carry no machine time (the procedure records the wall clock)."""

    def close(self) -> None:
        with contextlib.suppress(ProtocolError):
            self._call("close")
        if self._close is not None:
            self._close()
            self._close = None

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- server
def _error(request_id: object, name: str, message: str) -> dict[str, Any]:
    return {"id": request_id, "ok": False, "error": {"name": name, "message": message}}


def _set_table(machine: Machine, request: dict[str, Any]) -> None:
    centre = request.get("centre")
    machine.set_table(float(request["height"]), None if centre is None else tuple(centre))


def _place_reference(machine: SetupMachine, request: dict[str, Any]) -> None:
    machine.place_reference(str(request["name"]), float(request.get("level", 0.0)))


def _move_legs(machine: Machine, request: dict[str, Any]) -> dict[str, Any]:
    path = np.asarray(request["path"], dtype=float)
    move = machine.move_legs(path, float(request.get("feed_rate", DEFAULT_FEED_RATE)))
    return {**dataclasses.asdict(move), "encoders": move.encoders.tolist()}  # settled, duration, encoders, message


def _read_indicators(machine: Machine, request: dict[str, Any]) -> dict[str, Any]:
    readings = machine.read_indicators()
    return {"values": readings.values.tolist(), "in_travel": readings.in_travel.tolist()}


#: What the server does for each operation but ``hello``: its result (None: ``{}``).
_SERVED = {
    "set_table": _set_table,
    "mount_indicators": lambda machine, request: machine.mount_indicators(request["mount"]),
    "place_reference": _place_reference,
    "move_legs": _move_legs,
    "read_encoders": lambda machine, request: {"encoders": machine.read_encoders().tolist()},
    "read_indicators": _read_indicators,
    "log_event": lambda machine, request: machine.log_event(str(request["text"]), str(request.get("level", "INFO"))),
    "close": lambda machine, request: None,  # the session ends after the reply
}
OPERATIONS = ("hello", *_SERVED)


def handle(machine: Machine, line: str, name: str = "virtual PMC") -> tuple[dict[str, Any], bool]:
    """The reply to one request line, and whether the session should end."""
    try:
        request = json.loads(line)
    except json.JSONDecodeError as error:
        return _error(None, "MalformedRequest", f"not JSON ({error})"), False
    if not isinstance(request, dict) or "op" not in request:
        return _error(None, "MalformedRequest", "expected an object with 'id' and 'op'"), False
    return _reply(machine, request, name), request["op"] == "close"


def _reply(machine: Machine, request: dict[str, Any], name: str) -> dict[str, Any]:
    """The reply to a request: its operation's result, or the error it raised."""
    request_id, op = request.get("id"), request["op"]
    if op != "hello" and not (isinstance(op, str) and op in _SERVED):
        return _error(request_id, "UnknownOperation", f"{op!r}; expected one of {list(OPERATIONS)}")
    if op == "place_reference" and not isinstance(machine, SetupMachine):
        return _error(request_id, "NotSupported", f"{name} has no set-up references (only the plate's set_table)")
    try:
        if op == "hello":
            result = {"version": PROTOCOL_VERSION, "machine": name, "operations": list(OPERATIONS)}
        else:
            result = _SERVED[op](machine, request) or {}
    except MoveRefused as error:
        return _error(request_id, "MoveRefused", str(error))
    except HardwareError as error:
        return _error(request_id, type(error).__name__, str(error))
    except (KeyError, TypeError, ValueError) as error:
        return _error(request_id, "MalformedRequest", f"{op}: {type(error).__name__}: {error}")
    return {"id": request_id, "ok": True, "result": result}


def serve_stream(machine: Machine, reader: IO[str], writer: IO[str], name: str = "virtual PMC") -> None:
    """Answer requests from ``reader`` on ``writer`` until ``close`` or the end of input."""
    for line in filter(str.strip, reader):  # blank lines are no requests
        reply, done = handle(machine, line, name)
        writer.write(json.dumps(reply) + "\n")
        writer.flush()
        if done:
            return


def serve_tcp(
    machine: Machine,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    name: str = "virtual PMC",
    sessions: int | None = None,
    ready=None,
) -> None:
    """Serve ``machine`` on TCP, one client at a time (``sessions`` clients, or forever).

    ``ready`` is called with the bound port once the socket listens (``port`` 0
    picks a free one), never before: a client may connect as soon as it is told.

    Raises
    ------
    HardwareError
        If the address cannot be listened on (port taken, unknown host, no permission).
    """
    if not 0 <= port <= 65535:
        raise HardwareError(f"cannot listen on tcp://{host}:{port}: expected a port from 0 to 65535")
    try:
        server = socket.create_server((host, port))
    except OSError as error:
        busy = error.errno == errno.EADDRINUSE
        hint = "; is another server running there? choose another --port (0: any free one)" if busy else ""
        raise HardwareError(f"cannot listen on tcp://{host}:{port}: {error.strerror or error}{hint}") from None
    with server:
        if ready is not None:
            ready(server.getsockname()[1])
        for _ in itertools.count() if sessions is None else range(sessions):
            connection, peer = server.accept()
            logger.info("client %s connected", peer)
            with connection, connection.makefile("rw", encoding="utf-8", newline="\n") as stream:
                try:
                    serve_stream(machine, stream, stream, name)
                except (OSError, ValueError) as error:
                    logger.warning("client %s dropped: %s", peer, error)
