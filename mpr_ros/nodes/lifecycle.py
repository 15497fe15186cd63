"""A client of a managed node's lifecycle services (lifecycle_msgs/srv/ChangeState on ``<node>/change_state``,
GetState on ``<node>/get_state``), as nav2's lifecycle_manager drives its nodes: mpr_graph brings encoder_node
and agent_node up with it (configure, then activate), the tests drive every transition with it.

    client = LifecycleClient(node, executor, "/mpr/encoder_node")
    client.wait_for_services(30.0)
    client.change("configure", 60.0)   # True: the node is inactive now
    client.state(5.0)                  # "inactive"
"""
from __future__ import annotations

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node

TRANSITIONS = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
"""The transitions between the primary states, by the labels ``ros2 lifecycle set`` takes."""
GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive", "cleanup": "unconfigured"}
"""The state each transition ends in when it succeeds."""


class LifecycleTimeout(Exception):
    """A lifecycle service gave no answer in time."""


class LifecycleClient:
    """ChangeState and GetState of the managed node ``target`` (its fully qualified name), called through
    ``node`` (spun by ``executor`` while a call waits)."""

    def __init__(self, node: Node, executor, target: str):
        self.node, self.executor, self.target = node, executor, target
        self.change_client = node.create_client(ChangeState, f"{target}/change_state")
        self.state_client = node.create_client(GetState, f"{target}/get_state")

    def wait_for_services(self, timeout: float) -> bool:
        """Whether both services are offered within ``timeout`` s (discovery, then the node's start-up)."""
        return all(c.wait_for_service(timeout_sec=timeout) for c in (self.change_client, self.state_client))

    def _call(self, client, request, timeout: float):
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            client.remove_pending_request(future)
            raise LifecycleTimeout(f"{self.target}: {client.srv_name} gave no answer within {timeout:g} s")
        return future.result()

    def state(self, timeout: float) -> str:
        """The node's current state's label (unconfigured, inactive, active, finalized)."""
        return self._call(self.state_client, GetState.Request(), timeout).current_state.label

    def change(self, transition: str, timeout: float) -> bool:
        """Ask for ``transition`` (a TRANSITIONS label); whether the node reports success."""
        if transition not in TRANSITIONS:
            raise ValueError(f"transition must be one of {sorted(TRANSITIONS)}, got {transition!r}")
        request = ChangeState.Request(transition=Transition(id=TRANSITIONS[transition]))
        return self._call(self.change_client, request, timeout).success
