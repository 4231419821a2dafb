"""The stand-in's F/T sensor as a CAN node, and an emulated SLCAN adapter serving it on 127.0.0.1."""

from __future__ import annotations

import contextlib
import itertools
import os
import select
import socket
import threading
from collections.abc import Sequence

import can

from upaa.common.wire import can_frames as ft_can

_POLL_S = 0.05  # how often background threads look at their stop flag
_ids = itertools.count()


class FtCanSensor:
    """Answers every SYNC on `bus` with TPDO1+TPDO2 of the latest set_wrench(); counter +1 per SYNC.

    `answering = False` keeps the node on the bus but silent (a pulled or dead sensor); `status`
    is ORed into both TPDOs (e.g. ft_can.STATUS_FAULT). The caller owns and shuts down `bus`.
    """

    def __init__(self, bus: can.BusABC, node_id: int = 1, start: bool = True) -> None:
        self.bus, self.node_id = bus, node_id
        self.answering = True
        self.status = 0
        self.syncs = 0
        self.send_errors = 0
        self._wrench: tuple[float, ...] = (0.0,) * 6
        self._counter = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if start:
            self._thread = threading.Thread(target=self._run, name="ft-can-sensor", daemon=True)
            self._thread.start()

    def set_wrench(self, wrench6: Sequence[float]) -> None:
        """The wrench the next SYNC reports [N, Nm]; call it before publishing the state it belongs to."""
        w = tuple(float(v) for v in wrench6)
        if len(w) != 6:
            raise ValueError(f"wrench6 must have 6 values, got {len(w)}")
        self._wrench = w

    def serve_once(self, timeout_s: float) -> bool:
        """Handle one received frame (for use without the thread); True if it was a SYNC."""
        msg = self.bus.recv(timeout_s)
        if msg is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return False
        if not ft_can.is_sync(msg.arbitration_id, bytes(msg.data)):
            return False
        self.syncs += 1
        if not self.answering:
            return True
        frames = ft_can.encode_wrench(self._wrench, self._counter, self.status, self.node_id)
        self._counter = (self._counter + 1) % 256
        try:
            for f in frames:
                self.bus.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
        except can.CanError:
            self.send_errors += 1
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.serve_once(_POLL_S)
            except can.CanError:
                self.send_errors += 1
                self._stop.wait(_POLL_S)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None


def _slcan_line(msg: can.Message) -> bytes:
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + body + "\r").encode()


def _parse_frame(line: str) -> can.Message:
    kind = line[0]
    width = 8 if kind in "TR" else 3
    ident, dlc = int(line[1 : 1 + width], 16), int(line[1 + width])
    if dlc > 8:
        raise ValueError(f"DLC {dlc} > 8")
    if kind in "rR":
        return can.Message(arbitration_id=ident, is_extended_id=kind == "R", is_remote_frame=True, dlc=dlc)
    hexdata = line[2 + width :]
    if len(hexdata) != 2 * dlc:
        raise ValueError(f"{len(hexdata)} hex digits for DLC {dlc}")
    return can.Message(arbitration_id=ident, is_extended_id=kind == "T", data=bytes.fromhex(hexdata))


class SlcanServer:
    """A USB-CAN adapter speaking SLCAN (Lawicel) text over TCP to one client at a time.

    It bridges that client and `bus` (the emulated wire): client frames `tIIIL..`/`TIIIIIIIIL..`/`r`/`R`
    are sent on `bus` while the channel is open (O or L), and frames from `bus` go to the client.
    C, O, L, S0-S8, sXXXX, V, N and empty lines are accepted; only V and N get an answer; an
    unparseable line gets BEL. python-can opens it as interface "slcan", channel `self.url`.
    The caller owns and shuts down `bus`.
    """

    def __init__(self, bus: can.BusABC, port: int = 0, host: str = "127.0.0.1") -> None:
        self.bus = bus
        self.bad_lines = 0
        self.clients = 0
        self._open = False
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._listener = socket.create_server((host, port))
        self.host, self.port = self._listener.getsockname()[:2]
        self._threads = [
            threading.Thread(target=self._serve_tcp, name="slcan-tcp", daemon=True),
            threading.Thread(target=self._serve_bus, name="slcan-bus", daemon=True),
        ]
        for t in self._threads:
            t.start()

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def __enter__(self) -> SlcanServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def disconnect(self) -> None:
        """Drop the current client (as if the adapter were unplugged); a new one may connect."""
        with self._lock:
            client, self._client, self._open = self._client, None, False
        if client is not None:
            with contextlib.suppress(OSError):
                client.shutdown(socket.SHUT_RDWR)  # wakes the reader, which closes it

    def _serve_tcp(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._listener], [], [], _POLL_S)
            if not ready:
                continue
            conn, _ = self._listener.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._client, self._open = conn, False
            self.clients += 1
            try:
                self._read_client(conn)
            finally:
                with self._lock:
                    if self._client is conn:
                        self._client, self._open = None, False
                conn.close()

    def _read_client(self, conn: socket.socket) -> None:
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([conn], [], [], _POLL_S)
            if not ready:
                continue
            try:
                chunk = conn.recv(4096)
            except OSError:
                return
            if not chunk:
                return
            *lines, buf = (buf + chunk.replace(b"\n", b"\r")).split(b"\r")
            for line in lines:
                self._handle(conn, line.decode("ascii", "replace"))

    def _reply(self, conn: socket.socket, text: bytes) -> None:
        with contextlib.suppress(OSError):
            conn.sendall(text)

    def _handle(self, conn: socket.socket, line: str) -> None:
        head = line[:1]
        if line in ("O", "L"):
            self._open = True
        elif line == "C":
            self._open = False
        elif head in ("", "S", "s"):
            pass  # bitrate and the empty line python-can sends: nothing to do on an emulated wire
        elif line in ("V", "N"):
            self._reply(conn, b"V1013\r" if line == "V" else b"NUPAA\r")
        elif head in ("t", "T", "r", "R") and self._open:
            try:
                msg = _parse_frame(line)
            except (ValueError, IndexError):
                self.bad_lines += 1
                self._reply(conn, b"\a")
                return
            try:
                self.bus.send(msg)
            except can.CanError:
                self.bad_lines += 1
                self._reply(conn, b"\a")
        else:  # unknown command, or a frame while the channel is closed
            self.bad_lines += 1
            self._reply(conn, b"\a")

    def _serve_bus(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(_POLL_S)
            except can.CanError:
                self._stop.wait(_POLL_S)
                continue
            if msg is None or msg.is_error_frame:
                continue
            with self._lock:
                client, is_open = self._client, self._open
            if client is not None and is_open:
                self._reply(client, _slcan_line(msg))

    def close(self) -> None:
        """Stop both threads, drop the client and the listening socket; idempotent."""
        self._stop.set()
        self.disconnect()
        for t in self._threads:
            t.join()
        self._listener.close()


class FtCanDevice:
    """The stand-in's F/T device: FtCanSensor on an in-process wire, served by an SlcanServer.

    The controller opens can.Bus(interface="slcan", channel=device.url) as it would a USB adapter.
    """

    def __init__(self, port: int = 0, node_id: int = 1) -> None:
        wire = f"upaa-ft-{os.getpid()}-{next(_ids)}"
        self._buses = [can.Bus(interface="virtual", channel=wire) for _ in range(2)]
        try:
            self.sensor = FtCanSensor(self._buses[0], node_id)
            self.server = SlcanServer(self._buses[1], port)
        except BaseException:
            self.close()
            raise

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return self.server.url

    def set_wrench(self, wrench6: Sequence[float]) -> None:
        self.sensor.set_wrench(wrench6)

    def __enter__(self) -> FtCanDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for part in ("server", "sensor"):
            if hasattr(self, part):
                getattr(self, part).close()
        for bus in self._buses:
            bus.shutdown()
