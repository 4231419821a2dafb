"""shell.node.run_service (exit codes, the session always closed) and the lockstep Server, on a stand-in
node with no Zenoh."""

import logging
import threading
import time

import pytest

from upaa.services.shell.node import Arrival, DeadlockError, Mailbox, PeersNotReady, Server, run_service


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


class Msg:
    def __init__(self, seq: int) -> None:
        self.seq = seq


def put(box: Mailbox, seq: int) -> Arrival:
    arrival = Arrival(Msg(seq), time.monotonic(), "")
    box.put(seq, arrival)
    return arrival


def test_the_lockstep_server_handles_in_seq_order_in_the_callback_and_answers_a_repeat_again() -> None:
    node, box, handled, resent = StandInNode(), Mailbox(), [], []
    server = Server(
        node, box, lambda m: handled.append((m.seq, threading.current_thread().name)), resent.append
    )
    server.offer(put(box, 0))  # before run(): kept for it, not handled
    assert handled == []
    thread = threading.Thread(target=server.run, name="service")
    thread.start()
    try:
        deadline = time.monotonic() + 5.0
        while not handled and time.monotonic() < deadline:
            time.sleep(0.01)
        assert handled == [(0, "service")]  # what came before, by the service's thread
        for seq in (1, 2):
            server.offer(put(box, seq))  # as the subscriber's callback does
        server.offer(put(box, 2))  # a repeat: answered again, not handled again
        put(box, 4)  # 3 never came: skipped, as a realtime loss would be
        server.offer()
        me = threading.current_thread().name
        assert handled == [(0, "service"), (1, me), (2, me), (4, me)] and resent == [2]
    finally:
        node.stop.set()
        thread.join(5.0)
    assert not thread.is_alive()


def test_the_lockstep_server_raises_a_handler_failure_and_a_deadlock_in_the_service_thread() -> None:
    node, box = StandInNode(), Mailbox()

    def fail(msg) -> None:
        raise ValueError(f"bad {msg.seq}")

    server = Server(node, box, fail, lambda seq: None)
    threading.Timer(0.05, lambda: server.offer(put(box, 0))).start()
    with pytest.raises(ValueError, match="bad 0"):
        server.run()
    assert node.stop.is_set()
    node, box = StandInNode(), Mailbox()
    server = Server(node, box, lambda m: None, lambda seq: None, deadlock_s=0.3)
    with pytest.raises(DeadlockError, match="nothing after seq 0"):
        threading.Timer(0.05, lambda: server.offer(put(box, 0))).start()
        server.run()
    node, box = StandInNode(), Mailbox()  # the control: no message at all is no deadlock (not started)
    server = Server(node, box, lambda m: None, lambda seq: None, deadlock_s=0.3)
    threading.Timer(0.6, node.stop.set).start()
    server.run()
