"""A simulated UR's dashboard server (29999) and script port (30003) on loopback: line and program framing."""

from __future__ import annotations

import ipaddress
import logging
import socketserver
import threading
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger(__name__)

DASHBOARD_PORT, SCRIPT_PORT = 29999, 30003  # fixed in ur_rtde 1.6.5's control interface
WELCOME = "Connected: Universal Robots Dashboard Server"
MAX_PROGRAM = 1 << 20  # [B] a program larger than this is garbage: the connection is closed


class DashboardAnswers(Protocol):
    def answer(self, line: str) -> str: ...


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, host: str, port: int, handler: type[socketserver.BaseRequestHandler]) -> None:
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError(f"a simulated UR binds loopback only, got {host!r}")
        super().__init__((host, port), handler)
        self.thread = threading.Thread(target=self.serve_forever, args=(0.05,), daemon=True,
                                       name=f"ur-port:{self.server_address[1]}")  # fmt: skip
        self.thread.start()

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def close(self) -> None:
        self.shutdown()
        self.server_close()


def dashboard_server(answers: DashboardAnswers, host: str = "127.0.0.1",
                     port: int = DASHBOARD_PORT) -> _Server:  # fmt: skip
    """One line in, one line out, as a UR's dashboard server; 'quit' ends the connection."""

    class Handler(socketserver.StreamRequestHandler):
        def handle(self) -> None:
            self.wfile.write(f"{WELCOME}\n".encode())
            for raw in self.rfile:
                line = raw.decode("utf-8", "replace").strip()
                reply = answers.answer(line)
                self.wfile.write(f"{reply}\n".encode())
                if line == "quit":
                    return

    return _Server(host, port, Handler)


def script_server(on_program: Callable[[str], None], host: str = "127.0.0.1",
                  port: int = SCRIPT_PORT) -> _Server:  # fmt: skip
    """URScript programs as a UR's primary/secondary port frames them: 'def name():' .. a column-0 'end'.

    A line outside a def block is a one-line program of its own. Nothing is sent back (the real port
    streams robot state packets, which ur_rtde's script client never reads)."""

    class Handler(socketserver.StreamRequestHandler):
        def handle(self) -> None:
            program: list[str] = []
            size = 0
            for raw in self.rfile:
                line = raw.decode("utf-8", "replace").rstrip("\r\n")
                size += len(raw)
                if size > MAX_PROGRAM:
                    log.warning("script port: a program over %d B, connection closed", MAX_PROGRAM)
                    return
                if program:
                    program.append(line)
                    if line.rstrip() == "end":
                        on_program("\n".join(program) + "\n")
                        program, size = [], 0
                elif line.startswith(("def ", "sec ")):
                    program = [line]
                elif line.strip():
                    on_program(line + "\n")
                    size = 0

    return _Server(host, port, Handler)
