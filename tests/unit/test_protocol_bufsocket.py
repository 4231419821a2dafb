"""bufsocket://: pyserial's socket port with a receive buffer, as python-can's slcan reads it."""

from __future__ import annotations

import socket

import pytest
import serial

from upaa.services.controller.ft_source import buffered_socket_url


@pytest.fixture
def peer():
    """A listening socket on 127.0.0.1 and the bufsocket URL of it."""
    server = socket.create_server(("127.0.0.1", 0))
    try:
        yield server, buffered_socket_url(f"socket://127.0.0.1:{server.getsockname()[1]}")
    finally:
        server.close()


def test_one_recv_fills_the_buffer_and_reads_come_from_it(peer):
    server, url = peer
    port = serial.serial_for_url(url, timeout=0.5)
    conn, _ = server.accept()
    try:
        assert port.in_waiting == 0 and port.read(1) == b""  # nothing sent: the 0.5 s timeout
        conn.sendall(b"t1818000102030405060708\r")
        assert port.read(1) == b"t"  # waits for the first byte, then takes all that came
        assert port.in_waiting == 23
        assert b"".join(port.read(1) for _ in range(23)) == b"1818000102030405060708\r"
        conn.sendall(b"xyz")
        port.reset_input_buffer()
        assert port.in_waiting == 0
    finally:
        port.close()
        conn.close()


def test_a_closed_peer_is_an_error_and_a_wrong_scheme_is_refused(peer):
    server, url = peer
    port = serial.serial_for_url(url, timeout=0.5)
    conn, _ = server.accept()
    conn.close()
    try:
        with pytest.raises(serial.SerialException, match="disconnected"):
            port.read(1)
        with pytest.raises(serial.SerialException, match="bufsocket://"):
            port.from_url("socket://127.0.0.1:1")
    finally:
        port.close()
