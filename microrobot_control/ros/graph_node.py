"""What every node of the graph is to its process: the base class of the nodes.

``GraphNode`` goes before rclpy's ``Node`` or ``LifecycleNode`` in a node's bases. It holds
the intra-process bus the node was built with (None: every topic through DDS), makes the
node's publishers and subscriptions through it, and states the contract :func:`run` keeps
with a node: ``done`` ends the spin, ``exit_status`` is the process's, ``drain_s`` and
``flush_s`` bound the last turns, and ``before_exit`` speaks last while the context is still
valid. It is not called ``on_shutdown``: that is the callback of ``LifecycleNode``'s shutdown
transition, which takes the state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.qos import QoSProfile

from .endpoints import make_publisher, make_subscription
from .intra import IntraProcessBus


class GraphNode:
    """Base of the graph's nodes, before rclpy's ``Node`` or ``LifecycleNode``.

    Parameters
    ----------
    name : str
        The node's name.
    intra_process : IntraProcessBus or None, keyword-only
        The bus of the nodes composed with this one in its process (``chain``, ``sim_chain``);
        None: every topic through DDS.
    **kwargs
        For rclpy's node (``context``, ``parameter_overrides``, ``namespace``, ...).
    """

    #: True ends the process's spin (the node finished by itself, or failed).
    done: bool = False
    #: The process's exit status once it ends (0: success; 2: bad configuration).
    exit_status: int = 0
    #: Seconds the process keeps spinning after ``done`` so that answers in flight arrive.
    drain_s: float = 0.0
    #: Seconds the process waits at the end for its publishers' samples to be acknowledged.
    flush_s: float = 2.0

    def __init__(
        self, name: str, *, intra_process: IntraProcessBus | None = None, **kwargs: Any
    ) -> None:
        self.intra_process = intra_process
        super().__init__(name, **kwargs)  # rclpy's Node or LifecycleNode is next in the MRO

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile) -> Any:
        """A publisher of ``topic`` (through the bus when the topic is local to it)."""
        return make_publisher(self, msg_type, topic, qos, bus=self.intra_process)

    def subscription(
        self, msg_type: Any, topic: str, callback: Callable, qos: QoSProfile, *, raw: bool = False
    ) -> Any:
        """A subscription to ``topic``; on the bus (None returned) when the node has one."""
        return make_subscription(
            self,
            msg_type,
            topic,
            callback,
            qos,
            raw=raw,
            bus=self.intra_process,
        )

    def before_exit(self) -> None:
        """The node's last words, while the context is still valid (default: none)."""
