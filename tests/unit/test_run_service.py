"""shell.node.run_service: exit codes and the session always closed (a stand-in node, no Zenoh)."""

import logging
import threading

import pytest

from upaa.services.shell.node import DeadlockError, PeersNotReady, run_service


class StandInNode:
    service = "controller"

    def __init__(self) -> None:
        self.stop, self.closed = threading.Event(), 0

    def install_signal_handlers(self) -> None:
        pass

    def close(self) -> None:
        self.closed += 1


def raising(exc: BaseException):
    def body() -> None:
        raise exc

    return body


@pytest.mark.parametrize(
    ("body", "code"),
    [
        (lambda: None, 0),
        (raising(InterruptedError("stopped")), 0),
        (raising(DeadlockError("nothing after seq 4")), 3),
        (raising(PeersNotReady("controller: peers not ready after 60 s: ['robot']")), 1),
    ],
)
def test_exit_codes_and_the_node_is_always_closed(body, code, caplog) -> None:
    node = StandInNode()
    with caplog.at_level(logging.ERROR):
        assert run_service(node, body) == code
    assert node.closed == 1
    if code:
        (record,) = caplog.records  # one line, no traceback
        assert record.exc_info is None


def test_anything_else_propagates_after_closing() -> None:
    node = StandInNode()
    with pytest.raises(ValueError, match="bad"):
        run_service(node, raising(ValueError("bad")))
    assert node.closed == 1
