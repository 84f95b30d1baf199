"""The arming tool's requests: a request left unanswered is sent again (idempotent ones)."""

from __future__ import annotations

import os
import threading
import time

import pytest
import rclpy
from conftest import fresh_domain
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import Trigger

from microrobot_control.nodes import arming


@pytest.fixture
def context(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(fresh_domain()))
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_an_unanswered_request_is_sent_again_and_the_answer_taken(context) -> None:
    """The server takes no request for 1.5 s (as when its first answer is dropped): the first
    attempt gives up after ATTEMPT_S, the request goes again, and its answer is returned."""
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    server = rclpy.create_node("arming_test_server", context=context)
    requests: list[float] = []

    def answer(request, response):
        requests.append(time.monotonic())
        response.success, response.message = True, "reset"
        return response

    server.create_service(Trigger, "target/reset", answer)
    client_node = rclpy.create_node("arming_test_client", context=context)
    client = client_node.create_client(Trigger, "target/reset")
    assert client.wait_for_service(timeout_sec=10.0)
    executor = SingleThreadedExecutor(context=context)
    stop = threading.Event()

    def serve_late() -> None:
        time.sleep(1.5)
        executor.add_node(server)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=serve_late)
    thread.start()
    try:
        start = time.monotonic()
        result = arming._call(client_node, client, Trigger.Request(), start + 10.0)
        took = time.monotonic() - start
    finally:
        stop.set()
        thread.join()
        executor.shutdown()
        server.destroy_node()
        client_node.destroy_node()
    assert result is not None and result.success and result.message == "reset"
    assert len(requests) >= 2  # the first copy, taken late, and the one answered
    assert arming.ATTEMPT_S <= took < 5.0


def test_a_transition_is_not_sent_twice_on_a_guess(context) -> None:
    """Without an answer, a change_state request is one attempt: None, so that the caller
    reads the state instead of sending the transition again."""
    from lifecycle_msgs.srv import ChangeState

    server = rclpy.create_node("arming_test_silent", context=context)
    taken: list[int] = []
    server.create_service(ChangeState, "target/change_state", lambda q, r: taken.append(1) or r)
    client_node = rclpy.create_node("arming_test_client2", context=context)
    client = client_node.create_client(ChangeState, "target/change_state")
    assert client.wait_for_service(timeout_sec=10.0)
    try:  # the server never spins: nothing answers
        start = time.monotonic()
        result = arming._call(client_node, client, ChangeState.Request(), start + 10.0, again=False)
        took = time.monotonic() - start
    finally:
        server.destroy_node()
        client_node.destroy_node()
    assert result is None and taken == []
    assert arming.ATTEMPT_S <= took < arming.ATTEMPT_S + 1.0
