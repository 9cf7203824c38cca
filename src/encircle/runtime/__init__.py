"""A decentralized runtime: one process per vehicle over Zenoh, a world and camera emulator.

* :mod:`~encircle.runtime.agent`: one vehicle's sampled controller and filter,
  knowing only its own row of the graph;
* :mod:`~encircle.runtime.world`: the plant, the camera, the clock and the log;
* :mod:`~encircle.runtime.messages`: the versioned wire format (typed schemas) and its checks;
* :mod:`~encircle.runtime.keys`: a team's certificate authority, per-process
  certificates and message signatures;
* :mod:`~encircle.runtime.transport`: Zenoh, an in-memory bus, fault injection;
* :mod:`~encircle.runtime.launch`: process entry points and the launcher.

Importing this package does not import ``zenoh``; opening a
:class:`~encircle.runtime.transport.ZenohTransport` does (install the
``runtime`` extra, which also brings ``cryptography`` for ``--keys``). See
``docs/runtime.md``.
"""

from __future__ import annotations

from .agent import Agent, AgentRow
from .clock import NodeIO
from .config import Faults, RuntimeConfig
from .launch import Kill, LaunchReport, launch, run_agent, run_world
from .messages import SCHEMA_VERSION, Message, Rejected, decode, encode
from .transport import FaultyTransport, LocalBus, ZenohTransport
from .world import World

__all__ = [
    "SCHEMA_VERSION",
    "Agent",
    "AgentRow",
    "Faults",
    "FaultyTransport",
    "Kill",
    "LaunchReport",
    "LocalBus",
    "Message",
    "NodeIO",
    "Rejected",
    "RuntimeConfig",
    "World",
    "ZenohTransport",
    "decode",
    "encode",
    "launch",
    "run_agent",
    "run_world",
]
