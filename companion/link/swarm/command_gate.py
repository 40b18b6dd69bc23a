"""The operator-command gate: replays rejected, repeats merged, nothing important drowned.

Each command carries its operator's id and a counter (:mod:`companion.link.swarm.wire`): the
high 32 bits a random **session** of the sending tool, the low 32 bits its **sequence** in that
session (1, 2, …). The gate keeps, per operator and session, the last sequence it took: a
repeat of the same command (the tools send each one again until it is acknowledged) is a
*duplicate*, a lower one of that session a *replay*; a session it has not seen starts afresh.
No wall clock is involved: a laptop whose clock stepped back, or two laptops under one
operator name, are told apart by their sessions, and a ``land`` is never refused as older than
a ``start`` some other clock dated later. Memory is bounded: :data:`MAX_OPERATORS` operators,
:data:`MAX_SESSIONS` sessions each (least recently heard forgotten first), so another
operator's flood cannot wash out what one operator's session sent.

What was taken waits for the next control tick in one slot per command kind — the newest of
each kind — so a flood of ``start`` cannot push a ``land`` or a ``stop`` out; the tick gets
them back in the order they were taken.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from itertools import count
from typing import Any

from companion.link.swarm.wire import OperatorCommand

#: Operators remembered, and sessions per operator (least recently heard forgotten first).
MAX_OPERATORS = 64
MAX_SESSIONS = 64
SEQ_BITS = 32
SEQ_MASK = (1 << SEQ_BITS) - 1


def session_of(counter: int) -> int:
    return counter >> SEQ_BITS


def seq_of(counter: int) -> int:
    return counter & SEQ_MASK


def _touch(table: OrderedDict[int, Any], key: int, limit: int) -> None:
    table.move_to_end(key)
    while len(table) > limit:
        table.popitem(last=False)


@dataclass
class CommandGate:
    #: operator id → session → the last sequence taken
    last_seq: OrderedDict[int, OrderedDict[int, int]] = field(default_factory=OrderedDict)
    pending: dict[str, tuple[int, OperatorCommand]] = field(default_factory=dict)
    _order: count[int] = field(default_factory=count)

    def offer(self, c: OperatorCommand) -> str:
        """``accepted``, ``duplicate`` or ``replayed``."""
        sessions = self.last_seq.setdefault(c.operator_id, OrderedDict())
        session, seq = session_of(c.counter), seq_of(c.counter)
        last = sessions.get(session)
        if last is not None and seq <= last:
            return "duplicate" if seq == last else "replayed"
        sessions[session] = seq
        _touch(sessions, session, MAX_SESSIONS)
        _touch(self.last_seq, c.operator_id, MAX_OPERATORS)
        self.pending[c.command] = (next(self._order), c)
        return "accepted"

    def drain(self) -> tuple[OperatorCommand, ...]:
        """The waiting commands, in the order they were taken; the slots are emptied."""
        out = tuple(c for _, c in sorted(self.pending.values(), key=lambda oc: oc[0]))
        self.pending.clear()
        return out
