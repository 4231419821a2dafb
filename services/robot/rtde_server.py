"""An RTDE wire server (port 30004 protocol v2) on loopback, so tools written for a UR read the stand-in."""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import math
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from upaa.common.wire.messages import RobotState
from upaa.services.robot.rtde_variables import FORMATS, HEADER, INPUTS, OUTPUTS, Recipe, output_recipe

log = logging.getLogger(__name__)

MAX_PACKET = 16384  # a request larger than this is garbage (ur_rtde's default 'O' request is 1116 B)
PROTOCOL_VERSION = 2  # the only RTDE protocol version served (ur_rtde 1.6.5 asks for 2)
MAX_FREQUENCY_HZ = 500.0  # the e-Series controller rate (docs/ur10e.md, "The control period")


class _Garbage(Exception):
    """A protocol violation: the client is disconnected and counted."""


@dataclass
class RtdeServerCounters:
    connections: int = 0
    disconnects: int = 0  # every closed client, garbage included
    garbage_disconnects: int = 0  # bad size, unknown type, truncated, oversize or malformed payload
    rejected_connections: int = 0  # past max_clients
    slow_disconnects: int = 0  # a reader so slow that even replies piled up
    requests: int = 0
    packets_sent: int = 0
    packets_dropped: int = 0  # 'U' packets skipped for a slow reader (a UR skips them too)
    inputs_received: int = 0  # client 'U' packets for an input recipe (applied only through on_inputs)
    bad_states: int = 0  # published states that did not serialize (skipped)
    last_garbage: str = ""


@dataclass(frozen=True)
class InputRecipe:
    names: tuple[str, ...]
    packer: struct.Struct  # recipe id, then the fields
    vectors: tuple[int, ...]  # each field's value count (1: a scalar)

    def values(self, payload: bytes) -> dict[str, object]:
        flat, out, i = self.packer.unpack(payload)[1:], {}, 0
        for name, count in zip(self.names, self.vectors, strict=True):
            out[name] = flat[i] if count == 1 else tuple(flat[i : i + count])
            i += count
        return out


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    peer: str
    inbuf: bytearray = field(default_factory=bytearray)
    out: bytearray = field(default_factory=bytearray)
    partial_since: float | None = None
    want_write: bool = False
    next_out_id: int = 1  # a UR numbers output and input recipes separately, each from 1: ur_rtde's
    next_in_id: int = 1  # control interface sends its inputs as recipes 1..N after its output setup
    recipe: Recipe | None = None
    inputs: dict[int, InputRecipe] = field(default_factory=dict)
    started: bool = False
    last_state: RobotState | None = None
    last_ts: float = -math.inf
    last_send: float = -math.inf


class RtdeServer:
    """Serves any number of RTDE clients from one selector thread; `publish` is O(1) for the robot tick.

    A started client gets the newest published state, decimated to its requested frequency on the
    robot clock; while nothing new is published, the newest state is re-sent every keepalive_s so a
    client's read timeout (ur_rtde: 2.5 s) never trips while the simulation is paused.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        controller_version: tuple[int, int, int, int] = (5, 20, 0, 0),
        max_clients: int = 16,
        keepalive_s: float = 0.5,
        partial_timeout_s: float = 1.0,
        max_out_bytes: int = 256 * 1024,
        on_inputs: Callable[[dict[str, object]], None] | None = None,
    ) -> None:
        """on_inputs: called in the server thread with each 'U' input packet's {name: value}."""
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError(f"the RTDE server binds loopback only, got {host!r}")
        self.counters = RtdeServerCounters()
        self.version = tuple(int(v) for v in controller_version)
        self.max_clients, self.keepalive_s = max_clients, keepalive_s
        self.partial_timeout_s, self.max_out = partial_timeout_s, max_out_bytes
        self.on_inputs = on_inputs
        self._latest: RobotState | None = None
        self._registers: Mapping[str, object] = {}
        self._clients: dict[socket.socket, _Client] = {}
        self._inputs_in_use: dict[str, _Client] = {}
        self._closing = threading.Event()
        self._log_t = -math.inf
        self._listener = socket.create_server((host, port), backlog=16)
        self._listener.setblocking(False)
        self.host, self.port = self._listener.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._listener, selectors.EVENT_READ, "accept")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread = threading.Thread(target=self._run, name=f"rtde-server:{self.port}", daemon=True)
        self._thread.start()

    # -- the robot's side -----------------------------------------------------------------------
    def publish(self, state: RobotState, registers: Mapping[str, object] | None = None) -> None:
        """Hand the newest state to the server thread (kept by reference: do not mutate its arrays).

        registers: output values served instead of the state's (a simulated UR's output registers)."""
        self._latest, self._registers = state, registers or {}
        with contextlib.suppress(OSError):  # a wake-up is already pending, or the server is closed
            self._wake_w.send(b"\0")

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def close(self) -> None:
        """Stop the thread and close every socket; safe to call twice."""
        self._closing.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(5.0)
        self._wake_w.close()

    def __enter__(self) -> RtdeServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the server thread ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._closing.is_set():
                for key, mask in self._sel.select(timeout=0.05):
                    if key.data == "accept":
                        self._accept()
                    elif key.data == "wake":
                        self._drain_wake()
                    else:
                        self._service(key.data, mask)
                self._stream()
                self._expire_partials()
        finally:
            for client in list(self._clients.values()):
                self._drop(client, "server closing")
            self._sel.close()
            self._listener.close()
            self._wake_r.close()

    def _service(self, client: _Client, mask: int) -> None:
        try:
            if mask & selectors.EVENT_WRITE and client.sock in self._clients:
                self._flush(client)
            if mask & selectors.EVENT_READ and client.sock in self._clients:
                self._read(client)
        except Exception:  # a bug must cost one client, never the server
            log.exception("RTDE client %s: internal error", client.peer)
            self._drop(client, "internal error")

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def _accept(self) -> None:
        while True:
            try:
                sock, peer = self._listener.accept()
            except (BlockingIOError, OSError):
                return
            if len(self._clients) >= self.max_clients:
                self.counters.rejected_connections += 1
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, f"{peer[0]}:{peer[1]}")
            self._clients[sock] = client
            self._sel.register(sock, selectors.EVENT_READ, client)
            self.counters.connections += 1

    def _drop(self, client: _Client, reason: str = "", garbage: bool = False) -> None:
        if self._clients.pop(client.sock, None) is None:
            return
        self.counters.disconnects += 1
        if garbage:
            self.counters.garbage_disconnects += 1
            self.counters.last_garbage = f"{client.peer}: {reason}"
            now = time.monotonic()
            if now - self._log_t > 5.0:  # rate-limited
                self._log_t = now
                log.warning(
                    "RTDE client %s disconnected: %s (%d so far)",
                    client.peer,
                    reason,
                    self.counters.garbage_disconnects,
                )
        for name in [n for n, c in self._inputs_in_use.items() if c is client]:
            del self._inputs_in_use[name]
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(client.sock)
        client.sock.close()

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            truncated = bool(client.inbuf)
            self._drop(client, "truncated packet" if truncated else "", garbage=truncated)
            return
        client.inbuf += data
        consumed = False
        try:
            while len(client.inbuf) >= HEADER.size:
                size, kind = HEADER.unpack_from(client.inbuf)
                if size < HEADER.size:
                    raise _Garbage(f"bad size {size}")
                if size > MAX_PACKET:
                    raise _Garbage(f"oversize packet ({size} B)")
                if kind not in self._HANDLERS:
                    raise _Garbage(f"unknown packet type 0x{kind:02x}")
                if len(client.inbuf) < size:
                    break
                payload = bytes(client.inbuf[HEADER.size : size])
                del client.inbuf[:size]
                consumed = True
                reply = self._HANDLERS[kind](self, client, payload)
                if reply is not None:
                    self.counters.requests += 1
                    self._send(client, HEADER.pack(HEADER.size + len(reply), kind) + reply)
                if client.sock not in self._clients:
                    return
        except _Garbage as exc:
            self._drop(client, str(exc), garbage=True)
            return
        if not client.inbuf:
            client.partial_since = None
        elif consumed or client.partial_since is None:  # the stall clock runs from the last whole packet
            client.partial_since = time.monotonic()

    def _expire_partials(self) -> None:
        now = time.monotonic()
        for client in list(self._clients.values()):
            if client.partial_since is not None and now - client.partial_since > self.partial_timeout_s:
                self._drop(client, "truncated packet (stalled)", garbage=True)

    def _send(self, client: _Client, data: bytes) -> None:
        client.out += data
        if len(client.out) > 4 * self.max_out:
            self.counters.slow_disconnects += 1
            self._drop(client, "reader too slow")
            return
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.out) if client.out else 0
            del client.out[:sent]
        except BlockingIOError:
            pass
        except OSError:
            self._drop(client)
            return
        want = bool(client.out)
        if want != client.want_write:
            client.want_write = want
            events = selectors.EVENT_READ | (selectors.EVENT_WRITE if want else 0)
            self._sel.modify(client.sock, events, client)

    def _stream(self) -> None:
        state, registers = self._latest, self._registers
        if state is None:
            return
        now = time.monotonic()
        for client in list(self._clients.values()):
            recipe = client.recipe
            if not client.started or recipe is None:
                continue
            fresh = state is not client.last_state
            due = fresh and (
                state.timestamp - client.last_ts >= recipe.period_s - 1e-6 or state.timestamp < client.last_ts
            )
            if not (due or now - client.last_send >= self.keepalive_s):
                continue
            if len(client.out) > self.max_out:
                self.counters.packets_dropped += 1
                continue
            client.last_state, client.last_ts, client.last_send = state, state.timestamp, now
            try:
                packet = recipe.packet(state, registers)
            except (struct.error, TypeError, ValueError, OverflowError) as exc:
                self.counters.bad_states += 1
                log.warning("RTDE: state seq %s does not serialize: %s", state.seq, exc)
                continue
            self.counters.packets_sent += 1
            self._send(client, packet)

    # -- requests: each returns the one reply payload, or None for packets that take none ---------
    def _on_version(self, client: _Client, payload: bytes) -> bytes:
        if len(payload) != 2:
            raise _Garbage("'V' needs a uint16 protocol version")
        return bytes([struct.unpack(">H", payload)[0] == PROTOCOL_VERSION])

    def _on_urcontrol(self, client: _Client, payload: bytes) -> bytes:
        if payload:
            raise _Garbage("'v' takes no payload")
        return struct.pack(">4I", *self.version)

    def _on_outputs(self, client: _Client, payload: bytes) -> bytes:
        if len(payload) < 8:
            raise _Garbage("'O' needs a double frequency")
        frequency = struct.unpack_from(">d", payload)[0]
        if not (math.isfinite(frequency) and frequency > 0.0):
            raise _Garbage(f"'O' frequency must be > 0, got {frequency}")
        names = _names(payload[8:])
        types = [OUTPUTS[n][0] if n in OUTPUTS else "NOT_FOUND" for n in names]
        recipe_id = 0
        if "NOT_FOUND" not in types:
            recipe_id = self._new_id(client, "out")
            client.recipe = output_recipe(recipe_id, names, min(frequency, MAX_FREQUENCY_HZ))
        return bytes([recipe_id]) + ",".join(types).encode()

    def _on_inputs(self, client: _Client, payload: bytes) -> bytes:
        names = _names(payload)
        types = []
        for n in names:
            owner = self._inputs_in_use.get(n)
            types.append(
                "NOT_FOUND" if n not in INPUTS else "IN_USE" if owner not in (None, client) else INPUTS[n]
            )
        recipe_id = 0
        if all(t in FORMATS for t in types):
            recipe_id = self._new_id(client, "in")
            packer = struct.Struct(">B" + "".join(FORMATS[t] for t in types))
            counts = tuple(int(FORMATS[t][:-1] or 1) for t in types)  # "6d": 6 values
            client.inputs[recipe_id] = InputRecipe(tuple(names), packer, counts)
            self._inputs_in_use.update(dict.fromkeys(names, client))
        return bytes([recipe_id]) + ",".join(types).encode()

    def _on_start(self, client: _Client, payload: bytes) -> bytes:
        if payload:
            raise _Garbage("'S' takes no payload")
        ok = client.recipe is not None or bool(client.inputs)
        client.started = ok
        client.last_state, client.last_ts = None, -math.inf
        return bytes([ok])

    def _on_pause(self, client: _Client, payload: bytes) -> bytes:
        if payload:
            raise _Garbage("'P' takes no payload")
        client.started = False
        return b"\x01"

    def _on_data(self, client: _Client, payload: bytes) -> None:
        recipe = client.inputs.get(payload[0]) if payload else None
        if recipe is None or len(payload) != recipe.packer.size:
            raise _Garbage("'U' for no input recipe of this client, or of the wrong size")
        self.counters.inputs_received += 1
        if self.on_inputs is not None:
            self.on_inputs(recipe.values(payload))
        return None

    def _on_text(self, client: _Client, payload: bytes) -> None:
        return None  # a client's log message: accepted and ignored

    def _new_id(self, client: _Client, side: str) -> int:
        attr = f"next_{side}_id"
        recipe_id = getattr(client, attr)
        if recipe_id > 255:
            raise _Garbage("more than 255 recipes")
        setattr(client, attr, recipe_id + 1)
        return recipe_id

    _HANDLERS: dict[int, Callable[[RtdeServer, _Client, bytes], bytes | None]] = {
        ord("V"): _on_version,
        ord("v"): _on_urcontrol,
        ord("O"): _on_outputs,
        ord("I"): _on_inputs,
        ord("S"): _on_start,
        ord("P"): _on_pause,
        ord("U"): _on_data,
        ord("M"): _on_text,
    }


def _names(raw: bytes) -> list[str]:
    """Comma-joined ASCII names; ur_rtde leaves a trailing comma, so a last empty name is dropped."""
    try:
        names = raw.decode("ascii").split(",")
    except UnicodeDecodeError:
        raise _Garbage("names are not ASCII") from None
    if names and names[-1] == "":
        names.pop()
    if not names:
        raise _Garbage("a setup with no names")
    return names
