"""``arming``: the operator's commands to the actuation stage, from a shell.

``python -m microrobot_control.nodes.arming activate`` configures the coil driver (a lifecycle
node) if it is unconfigured and activates it, retrying while activation is refused (the driver
refuses until it sees exactly one controller publishing ``gradient_command``) up to
``--timeout``. ``deactivate`` ramps it down. ``reset`` clears latched faults: the controller's
first (so that it commands again), then the coil driver's (which re-arms with the controller it
then sees and ramps up). ``state`` prints the coil driver's lifecycle state.

Exit status: 0 done, 1 refused or timed out (one line saying why), 2 bad arguments.
``scripts/run_graph`` activates the coil driver once the chain is up.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import Trigger

#: How long one request waits for its answer before it is sent again [s]. Fast DDS drops a
#: service's response when the client's reader has not matched yet ("failed to send response
#: (timeout)" in the server's log): a clean-clone run's arming waited its whole 60 s for an
#: answer dropped so. Sent again once discovery has completed, a request is answered in
#: milliseconds (the round trip here is under 2 ms at p99); 1 s leaves a loaded machine's
#: stalls room before a second copy goes out.
ATTEMPT_S = 1.0


def _call(node, client, request, deadline: float, *, again: bool = True):
    """The answer to ``request``, or None if none came by ``deadline`` (monotonic [s]).

    With ``again`` (requests that may be repeated: reading the state, a reset) the request is
    sent again every ``ATTEMPT_S`` without an answer. Without, one attempt of ``ATTEMPT_S``:
    the caller finds out from the state what happened to it.
    """
    if not client.wait_for_service(timeout_sec=max(deadline - time.monotonic(), 0.0)):
        return None
    executor = SingleThreadedExecutor(context=node.context)  # the node's own context
    try:
        while True:
            future = client.call_async(request)
            wait = min(ATTEMPT_S, max(deadline - time.monotonic(), 0.0))
            rclpy.spin_until_future_complete(node, future, executor=executor, timeout_sec=wait)
            if future.done():
                return future.result()
            client.remove_pending_request(future)
            if not again or time.monotonic() >= deadline:
                return None
    finally:
        executor.shutdown()


def _state(node, target: str, deadline: float) -> int | None:
    client = node.create_client(GetState, f"{target}/get_state")
    result = _call(node, client, GetState.Request(), deadline)
    return None if result is None else result.current_state.id


def _transition(node, target: str, transition: int, deadline: float) -> bool | None:
    """True or False as the node answered, None without an answer (read the state again: a
    transition is not sent twice on a guess)."""
    client = node.create_client(ChangeState, f"{target}/change_state")
    request = ChangeState.Request()
    request.transition.id = transition
    result = _call(node, client, request, deadline, again=False)
    return None if result is None else bool(result.success)


def twice(node, target: str) -> str:
    """'' unless two nodes answer to ``target`` (another graph in the domain)."""
    time.sleep(0.5)  # let discovery show the graph
    name = target.rsplit("/", 1)[-1]
    found = [n for n, _ in node.get_node_names_and_namespaces() if n == name]
    if len(found) > 1:
        return f"{len(found)} nodes named {name} in this domain (another graph?): arming neither"
    return ""


def activate(node, target: str, deadline: float) -> str:
    """'' when ``target`` is active, else why not."""
    why = twice(node, target)
    if why:
        return why
    while True:
        state = _state(node, target, deadline)
        if state is None:
            return f"no lifecycle node {target} answered"
        if state == State.PRIMARY_STATE_ACTIVE:
            return ""
        if state == State.PRIMARY_STATE_UNCONFIGURED:
            done = _transition(node, target, Transition.TRANSITION_CONFIGURE, deadline)
            if done is False:
                return f"{target} refused to configure"
            continue  # configured, or no answer: the state says which
        if state == State.PRIMARY_STATE_INACTIVE:
            done = _transition(node, target, Transition.TRANSITION_ACTIVATE, deadline)
            if done:
                return ""
            if time.monotonic() >= deadline:
                return f"{target} refused to arm (its log says why)"
            if done is False:
                time.sleep(0.2)  # refused: not yet exactly one controller in sight
            continue
        return f"{target} is in lifecycle state {state}, cannot activate"


def deactivate(node, target: str, deadline: float) -> str:
    """'' when ``target`` is no longer active (it ramps down), else why not."""
    while True:
        state = _state(node, target, deadline)
        if state is None:
            return f"no lifecycle node {target} answered"
        if state != State.PRIMARY_STATE_ACTIVE:
            return ""
        done = _transition(node, target, Transition.TRANSITION_DEACTIVATE, deadline)
        if done is False or time.monotonic() >= deadline:
            return f"{target} did not deactivate"


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="arming", description=__doc__.split("\n\n")[1])
    parser.add_argument("command", choices=("activate", "deactivate", "reset", "state"))
    parser.add_argument("--node", default="coil_driver", help="the coil driver's name")
    parser.add_argument("--controller", default="controller", help="the controller's name")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait [s]")
    opts = parser.parse_args(sys.argv[1:] if args is None else args)
    rclpy.init()
    node = rclpy.create_node("arming")
    deadline = time.monotonic() + opts.timeout
    why = ""
    try:
        if opts.command == "activate":
            why = activate(node, opts.node, deadline)
        elif opts.command == "deactivate":
            why = deactivate(node, opts.node, deadline)
        elif opts.command == "state":
            state = _state(node, opts.node, deadline)
            why = "" if state is not None else f"no lifecycle node {opts.node} answered"
            if state is not None:
                print(f"{opts.node}: lifecycle state {state}")
        else:
            for target in (opts.controller, opts.node):
                client = node.create_client(Trigger, f"{target}/reset")
                result = _call(node, client, Trigger.Request(), deadline)
                if result is None:
                    why = f"no {target}/reset service answered"
                    break
                print(f"{target}: {result.message}")
                if not result.success:
                    why = f"{target} refused the reset: {result.message}"
                    break
    except KeyboardInterrupt:
        why = "interrupted"
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if why:
        print(f"arming: {opts.command}: {why}", file=sys.stderr)
        return 1
    if opts.command in ("activate", "deactivate"):
        print(f"arming: {opts.node} {opts.command}d")
    return 0


if __name__ == "__main__":
    sys.exit(main())
