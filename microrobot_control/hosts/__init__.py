"""Hosts: the graph spread over network stacks of its own (Linux network namespaces).

``link`` is the model of a network link (delay, jitter, loss: what ``tc netem`` does), and
``switch`` a userspace Ethernet switch between TAP devices that applies it, for kernels built
without ``sch_netem``. ``scripts/run_hosts`` builds the hosts and runs the graph on them.
"""

from .link import DelayLine, LinkError, LinkModel, LinkProperties, LinkStatistics

__all__ = ["DelayLine", "LinkError", "LinkModel", "LinkProperties", "LinkStatistics"]
