"""What the operator's tools send: one command, counted, under the operator's name.

``companion swarm`` and the demo both go through :func:`send_command`; the command's counter
is this process's :func:`~companion.link.zenoh_link.next_counter` (UNIX µs, never repeating) and
its operator id that of ``security.operator`` (with ``mtls`` also the certificate the session
presents), so the drones can refuse replays (:mod:`companion.link.commands`).
"""

from __future__ import annotations

import time

from companion.config import SwarmConfig, zenoh_json5
from companion.link.wire import OperatorCommand, operator_id


def send_command(cfg: SwarmConfig, command: str, target_id: int | None = None) -> bool:
    """Send ``command`` to drone ``target_id`` (or all); whether any drone was listening."""
    from companion.link import zenoh_link

    cmd = OperatorCommand(command, target_id, zenoh_link.next_counter(), time.time(),
                          operator_id(cfg.security.operator))
    return zenoh_link.send_command(zenoh_json5(cfg, None), cfg.swarm.name, cmd)
