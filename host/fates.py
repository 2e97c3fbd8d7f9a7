"""What became of every plan a command downloaded: one fate per plan, one summary line per fate
(README "Fault handling"), and whether everything fired as planned (the exit status)."""
from __future__ import annotations

from collections import defaultdict
from typing import Any, Iterable

from host.download_core import Plan
from plc_logic.codec import FireRecord
from plc_logic.layout import FLAG

FIRED = ("fired", "clamped")  # the ports opened for the whole (clamped: the maximum) duration
MAX_IDS = 20  # ids named per summary line


def outcome(rec: FireRecord) -> str:
    """One word for a fire-log record: fired, clamped, late, watchdog, restart, cut, invalid."""
    f = rec.flags
    if f & FLAG["invalid"]:
        return "invalid"
    if f & FLAG["late"]:
        return "late"
    restart = FLAG.get("restart", 0)
    if f & (FLAG["watchdog"] | restart):
        if not f & FLAG["not_fired"]:
            return "cut"
        return "restart" if f & restart else "watchdog"
    return "clamped" if f & FLAG["clamped"] else "fired"


WHY = {
    "late": "reached after its pulse (plus the late tolerance): skipped, never fired late",
    "watchdog": "cancelled by the PLC's watchdog (the host heartbeat stopped) and not resendable in time",
    "restart": "dropped by a PLC restart and not resendable in time",
    "cut": "cut short while blowing (watchdog or PLC restart)",
    "invalid": "rejected by the PLC as invalid",
    "ring_full": "never published: the plan ring stayed full",
    "clobbered": "its ring slot was overwritten by a replayed write and its pulse is past",
    "unresolved": "no fire-log record came back",
}


class Fates:
    """Plans by fate, with their ids."""

    def __init__(self) -> None:
        self.ids: dict[str, list[Any]] = defaultdict(list)

    def record(self, rec: FireRecord, ident: Any) -> str:
        word = outcome(rec)
        self.ids[word].append(ident)
        return word

    def lost(self, plan: Plan, reason: str) -> None:
        self.ids[reason].append(plan.ident)

    def unresolved(self, idents: Iterable[Any]) -> None:
        self.ids["unresolved"].extend(idents)

    @property
    def ok(self) -> bool:
        """Every plan fired as planned."""
        return all(word in FIRED for word, ids in self.ids.items() if ids)

    def lines(self) -> list[str]:
        """One line per fate: its count, what it means, the ids of those that did not fire."""
        out = []
        for word in sorted(self.ids, key=lambda w: (w not in FIRED, w)):
            ids = self.ids[word]
            if not ids:
                continue
            line = f"{word}: {len(ids)} plan{'s' * (len(ids) != 1)}"
            if word not in FIRED:
                named = ", ".join(repr(i) for i in ids[:MAX_IDS]) + (", ..." if len(ids) > MAX_IDS else "")
                line += f" ({WHY.get(word, word)}): ids {named}"
            out.append(line)
        return out
