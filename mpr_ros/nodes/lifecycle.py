"""A client of a managed node's lifecycle services (lifecycle_msgs/srv/ChangeState on ``<node>/change_state``,
GetState on ``<node>/get_state``), as nav2's lifecycle_manager drives its nodes: mpr_graph brings encoder_node
and agent_node up with it (configure, then activate), the tests drive every transition with it.

    client = LifecycleClient(node, executor, "/mpr/encoder_node")
    client.wait_for_services(30.0)
    client.change("configure", 60.0)   # True: the node is inactive now
    client.state(5.0)                  # "inactive"
"""
from __future__ import annotations

import time

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured",
        "shutdown": "finalized"}
"""The transitions, by the labels ``ros2 lifecycle set`` takes, and the state each ends in when it succeeds
(shutdown: from any primary state)."""


class LifecycleTimeout(Exception):
    """A lifecycle service gave no answer in time, or its node exited first."""


class LifecycleClient:
    """ChangeState and GetState of the managed node ``target`` (its fully qualified name), called through
    ``node`` (spun by ``executor`` while a call waits). ``alive``: whether the target's process still runs
    (a call stops waiting when it does not)."""

    def __init__(self, node: Node, executor, target: str, alive=lambda: True):
        self.node, self.executor, self.target, self.alive = node, executor, target, alive
        self.change_client = node.create_client(ChangeState, f"{target}/change_state")
        self.state_client = node.create_client(GetState, f"{target}/get_state")

    def wait_for_services(self, timeout: float) -> bool:
        """Whether both services are offered within ``timeout`` s (discovery, then the node's start-up)."""
        return all(c.wait_for_service(timeout_sec=timeout) for c in (self.change_client, self.state_client))

    def _call(self, client, request, timeout: float):
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and self.alive() and time.monotonic() < deadline:
            self.executor.spin_until_future_complete(future, timeout_sec=0.1)
        if not future.done():
            client.remove_pending_request(future)
            why = f"within {timeout:g} s" if self.alive() else "before the node exited"
            raise LifecycleTimeout(f"{self.target}: {client.srv_name} gave no answer {why}")
        return future.result()

    def state(self, timeout: float) -> str:
        """The node's current state's label (unconfigured, inactive, active, finalized)."""
        return self._call(self.state_client, GetState.Request(), timeout).current_state.label

    def change(self, transition: str, timeout: float) -> bool:
        """Ask for ``transition`` (a GOAL label); whether the node reports success (false also for a
        transition its current state has not)."""
        if transition not in GOAL:
            raise ValueError(f"transition must be one of {sorted(GOAL)}, got {transition!r}")
        # by label: the node finds the transition of that label from its current state (the id of shutdown
        # depends on the state)
        request = ChangeState.Request(transition=Transition(label=transition))
        return self._call(self.change_client, request, timeout).success
