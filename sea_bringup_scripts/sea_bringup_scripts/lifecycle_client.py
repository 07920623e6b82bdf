"""Client side of the ROS 2 managed lifecycle: query and drive other nodes' states.

Used by ``sea run`` (which configures and activates the plant and the controller, and at the
end deactivates, cleans up and shuts them down) and by ``sea check-driver``. It talks to the
standard services of an rclpy or rclcpp lifecycle node ``<node>/get_state`` and
``<node>/change_state`` (lifecycle_msgs/srv/GetState, ChangeState); every call is bounded by
a timeout and a failure is a :class:`LifecycleError` naming the node and the transition.

The client spins an executor while it waits: its own, holding only its node (so that it can
share a context with other nodes without running their callbacks), or the caller's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.client import Client
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

#: Transition labels of lifecycle_msgs/msg/Transition, by the primary state they lead to (the
#: three shutdown transitions share the label ``shutdown``).
TRANSITION_GOALS = {
    "configure": "inactive",
    "activate": "active",
    "deactivate": "inactive",
    "cleanup": "unconfigured",
    "shutdown": "finalized",
}
#: Default bound on one service call, s.
DEFAULT_TIMEOUT_S = 10.0
#: Period of the repeated requests of a call that changes nothing, s.
RETRY_S = 0.5
# Longest single wait of the client's executor, s.
_POLL_S = 0.01


class LifecycleError(RuntimeError):
    """A lifecycle query or transition that failed or timed out.

    Attributes
    ----------
    node : str
        Name of the node (as given to the client).
    transition : str
        Transition label, or ``get_state``.
    """

    def __init__(self, node: str, transition: str, reason: str) -> None:
        super().__init__(f"node {node}: {transition} failed: {reason}")
        self.node = node
        self.transition = transition


class LifecycleClient:
    """Calls the lifecycle services of other nodes from a node of its own.

    Parameters
    ----------
    context : rclpy.context.Context
        An initialised context.
    name : str
        Name of the client's node.
    executor : Executor, optional
        Spun while waiting for a response (with the caller's nodes in it, their callbacks
        run meanwhile); by default an executor of the client's node alone.
    on_wait : callable, optional
        Called at every poll of a wait; it may raise to abort the wait (e.g. when the node's
        process died, or a signal came).
    """

    def __init__(
        self,
        context: object,
        name: str,
        executor: Executor | None = None,
        on_wait: Callable[[], None] = lambda: None,
    ) -> None:
        self.node = Node(name, context=context)
        self._on_wait = on_wait
        self._own_executor = executor is None
        self._executor = SingleThreadedExecutor(context=context) if executor is None else executor
        self._executor.add_node(self.node)
        self._clients: dict[tuple[str, str], Client] = {}

    def _client(self, node: str, service: str, srv_type: type) -> Client:
        key = (node, service)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, f"{node}/{service}")
        return self._clients[key]

    def call(
        self,
        node: str,
        what: str,
        service: str,
        srv_type: type,
        request: object,
        timeout_s: float,
        *,
        repeat: bool = False,
    ) -> object:
        """Wait for ``node``'s ``service``, call it, spin until the response.

        Any service of the node (``sea run`` asks the recorder's ``~/matched`` too). With
        ``repeat`` (only for a request that changes nothing) the request is sent again every
        :data:`RETRY_S` until one is answered. A time-out is a LifecycleError naming the node
        and ``what`` was asked.
        """
        client = self._client(node, service, srv_type)
        deadline = time.monotonic() + timeout_s
        return self._round_trip(client, request, deadline, repeat, node, what)

    def _round_trip(
        self, client: Client, request: object, deadline: float, repeat: bool, node: str, what: str
    ) -> object:
        """The response to ``request``, once the service shows, by the monotonic ``deadline``.

        Sent again every :data:`RETRY_S` if ``repeat``.
        """
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise LifecycleError(node, what, f"no {client.srv_name} service in time")
            self._poll()
        futures, sent = [], -math.inf
        while not any(f.done() for f in futures):
            now = time.monotonic()
            if now > deadline:
                for future in futures:
                    client.remove_pending_request(future)
                raise LifecycleError(node, what, "no response in time")
            if not futures or (repeat and now - sent > RETRY_S):
                futures.append(client.call_async(request))
                sent = now
            self._poll()
        answered = next(f for f in futures if f.done())
        for future in futures:
            if future is not answered and not future.done():
                client.remove_pending_request(future)
        return answered.result()

    def _wait_matched(self, node: str, deadline: float, what: str) -> None:
        """Until ``node`` has matched every client made so far (so a request is not dropped).

        A server drops the response to a client it has not matched yet, and a transition must
        not be requested twice. One participant's endpoints are matched in the order they were
        made, so an answered round trip of a probe client made after them proves the rest.
        """
        probe = self.node.create_client(GetState, f"{node}/get_state")
        try:
            self._round_trip(probe, GetState.Request(), deadline, True, node, what)
        finally:
            self.node.destroy_client(probe)

    def _poll(self) -> None:
        self._on_wait()
        self._executor.spin_once(timeout_sec=_POLL_S)

    def wait_for_node(self, node: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
        """Whether ``node``'s ``get_state`` and ``change_state`` services appear in time."""
        clients = [
            self._client(node, "get_state", GetState),
            self._client(node, "change_state", ChangeState),
        ]
        deadline = time.monotonic() + timeout_s
        while not all(c.service_is_ready() for c in clients):
            if time.monotonic() > deadline:
                return False
            self._poll()
        return True

    def get_state(self, node: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> str:
        """Label of ``node``'s current lifecycle state (e.g. ``unconfigured``, ``active``)."""
        response = self.call(
            node, "get_state", "get_state", GetState, GetState.Request(), timeout_s, repeat=True
        )
        return response.current_state.label

    def change_state(self, node: str, transition: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> str:
        """Trigger ``transition`` (a label of :data:`TRANSITION_GOALS`) on ``node``.

        Returns
        -------
        str
            The state reached (the transition's goal).

        Raises
        ------
        LifecycleError
            The node refused the transition or failed it (its state is then named), or a
            service did not answer within ``timeout_s`` (s).
        """
        if transition not in TRANSITION_GOALS:
            raise ValueError(f"unknown transition {transition!r}: one of {list(TRANSITION_GOALS)}")
        deadline = time.monotonic() + timeout_s
        request = ChangeState.Request(transition=Transition(label=transition))
        self._client(node, "change_state", ChangeState)
        self._wait_matched(node, deadline, transition)
        remaining = max(0.0, deadline - time.monotonic())
        response = self.call(node, transition, "change_state", ChangeState, request, remaining)
        if not response.success:
            try:
                state = self.get_state(node, max(0.0, deadline - time.monotonic()))
            except LifecycleError:
                state = "unknown"
            raise LifecycleError(node, transition, f"the node refused or failed it (now {state})")
        return TRANSITION_GOALS[transition]

    def close(self) -> None:
        """Destroy the client's node (the context stays)."""
        if self._own_executor:
            self._executor.shutdown()
        else:
            self._executor.remove_node(self.node)
        self.node.destroy_node()
