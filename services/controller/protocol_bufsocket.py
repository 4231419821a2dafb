"""pyserial's socket:// port with a receive buffer: bufsocket://HOST:PORT, for python-can's slcan.

python-can's slcan reads its port one byte at a time, and pyserial's socket handler makes each byte a
select and a recv: about 130 system calls for one F/T answer (two frames, 44 bytes). This port reads
what the socket holds in one recv and serves the bytes from memory; otherwise it is pyserial's.
pyserial finds it by the URL's scheme once the package is in serial.protocol_handler_packages.
"""

from __future__ import annotations

import select

import serial
from serial.urlhandler import protocol_socket

SCHEME = "bufsocket"
_CHUNK = 4096


class Serial(protocol_socket.Serial):
    """A socket:// port whose reads come from a buffer filled by one recv of all that has arrived."""

    def open(self) -> None:
        self._rx = bytearray()
        super().open()

    def from_url(self, url: str) -> tuple[str, int]:
        if not url.startswith(f"{SCHEME}://"):
            raise serial.SerialException(f"expected {SCHEME}://HOST:PORT, got {url!r}")
        return super().from_url("socket://" + url[len(SCHEME) + 3 :])

    def _fill(self, timeout_s: float | None) -> None:
        """Append what the socket holds, waiting at most timeout_s (None: until something comes)."""
        if self._socket is None:
            raise serial.PortNotOpenError()
        ready, _, _ = select.select([self._socket], [], [], timeout_s)
        if not ready:
            return
        try:
            data = self._socket.recv(_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:
            raise serial.SerialException(f"read failed: {exc}") from exc
        if not data:
            raise serial.SerialException("socket disconnected")
        self._rx += data

    @property
    def in_waiting(self) -> int:
        if not self._rx:
            self._fill(0.0)
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        if not self._rx:
            self._fill(self._timeout)
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def reset_input_buffer(self) -> None:
        self._rx = bytearray()
        super().reset_input_buffer()
