"""The swarm's Zenoh key expressions, in one place (``<swarm>`` is one key chunk)::

    swarm/<swarm>/agent/<id>/state   full-rate AgentState (control rate); a drone subscribes
                                     only to its two ring neighbours' keys
                                     (the console: swarm/<swarm>/agent/*/state)
    swarm/<swarm>/roster/<id>        low-rate AgentState (~1-2 Hz); everybody subscribes to
                                     swarm/<swarm>/roster/*
    swarm/<swarm>/alive/<id>         liveliness token of a running companion
    swarm/<swarm>/cmd/all            OperatorCommand for the whole swarm (target_id None)
    swarm/<swarm>/cmd/<id>           OperatorCommand for one drone (target_id == id)

Pure: no zenoh import. :meth:`SwarmKeys.id_in` parses a received key back to its agent id, so
a message whose content contradicts its key can be rejected.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from companion.link.swarm.wire import MAX_AGENT_ID

_CHUNK_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


@dataclass(frozen=True, slots=True)
class SwarmKeys:
    """The key expressions of one swarm (see the module docstring)."""

    swarm: str

    def __post_init__(self) -> None:
        if not _CHUNK_RE.match(self.swarm):
            raise ValueError(
                f"swarm name must be one key chunk of letters, digits, '_', '-', '.';"
                f" got {self.swarm!r}"
            )

    @property
    def prefix(self) -> str:
        return f"swarm/{self.swarm}"

    def state(self, agent_id: int) -> str:
        return f"{self.prefix}/agent/{check_id(agent_id)}/state"

    @property
    def state_all(self) -> str:
        return f"{self.prefix}/agent/*/state"

    def roster(self, agent_id: int) -> str:
        return f"{self.prefix}/roster/{check_id(agent_id)}"

    @property
    def roster_all(self) -> str:
        return f"{self.prefix}/roster/*"

    def alive(self, agent_id: int) -> str:
        return f"{self.prefix}/alive/{check_id(agent_id)}"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/*"

    def cmd(self, target_id: int | None) -> str:
        return f"{self.prefix}/cmd/{'all' if target_id is None else check_id(target_id)}"

    def id_in(self, key: str, kind: str) -> int | None:
        """The agent id in ``key`` if it is a ``kind`` key of this swarm, else ``None``.

        ``kind`` is ``"state"``, ``"roster"``, ``"alive"`` or ``"cmd"`` (``cmd/all`` → None).
        """
        p = self.prefix + "/"
        if not key.startswith(p):
            return None
        parts = key[len(p) :].split("/")
        is_state = len(parts) == 3 and parts[0] == "agent" and parts[2] == "state"
        is_flat = len(parts) == 2 and parts[0] == kind
        if not (is_state if kind == "state" else is_flat and kind in ("roster", "alive", "cmd")):
            return None
        chunk = parts[1]
        if not chunk.isdigit() or len(chunk) > 5:
            return None
        agent_id = int(chunk)
        return agent_id if agent_id <= MAX_AGENT_ID else None


def check_id(agent_id: int) -> int:
    """``agent_id`` if it is a valid agent id (an int in 0..MAX_AGENT_ID), else ``ValueError``."""
    if isinstance(agent_id, bool) or not isinstance(agent_id, int):
        raise ValueError(f"agent id must be an int, got {agent_id!r}")
    if not 0 <= agent_id <= MAX_AGENT_ID:
        raise ValueError(f"agent id must be in [0, {MAX_AGENT_ID}], got {agent_id}")
    return agent_id


