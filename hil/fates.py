"""Every piece's fate: one value of FATES (README "HIL", "Faults"), from what the PLC logged and
what the host's download core reported (`hil.faults.Ledger`). The values add up to the pieces;
`fired_twice` counts the plans with more than one record of a blow (it must be 0).
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from hil.faults import Ledger
from hil.host import PlanLog
from host.fates import outcome
from plc_logic.codec import FireRecord
from plc_logic.layout import FLAG

FATES = {
    "fired": "the PLC fired its plan",
    "resent": "the PLC fired its plan after the host published it again (a PLC restart, a watchdog cancel "
              "or a clobbered ring slot had taken the first one)",
    "late": "the PLC skipped its plan: it got there more than the late tolerance after the pulse (a delayed link, "
            "a stalled camera, an encoder jump)",
    "cancelled": "the PLC cancelled its plan (its watchdog: the host heartbeat stopped; or its restart on the "
                 "retained block) and the pulse was too near to publish it again",
    "rejected": "the PLC rejected its plan as invalid",
    "lost": "published, then lost with the PLC's data block (a restart on a fresh block) too near its pulse to "
            "publish again; the host reported it",
    "pending": "published, still in the PLC when the run ended",
    "dropped": "planned, never published (the ring stayed full: the rig drops; or the host died first)",
    "refused": "the planner made no plan of its detection (pieces.csv plan_error says why)",
    "missed": "its detection reached no planner: the host was down when the camera's frame came",
    "not planned": "no plan was wanted: the cameras called it coal or never reported it",
}


def _failed(rec: FireRecord) -> str:
    """The fate of a plan whose last record is a blow that never happened (host.fates' word)."""
    return {"late": "late", "invalid": "rejected"}.get(outcome(rec), "cancelled")


def fates(log: PlanLog, ledger: Ledger) -> tuple[np.ndarray, dict[int, tuple[FireRecord, int]], int]:
    """(fate per piece, the record that speaks for each piece (its blow, else its last), plans
    fired more than once)."""
    n = log.n
    recs = ledger.by_piece(log.lane, log.fire_pulse)
    published = {i for pieces in ledger.pubs.values() for i in pieces}
    out = np.empty(n, dtype=object)
    final: dict[int, tuple[FireRecord, int]] = {}
    twice = 0
    for i in range(n):
        mine = recs.get(i, [])
        blown = [r for r in mine if not r[0].flags & FLAG["not_fired"]]
        twice += len(blown) > 1
        if blown:
            out[i] = "resent" if i in ledger.resent else "fired"
            final[i] = blown[0]
        elif mine:
            out[i] = _failed(mine[-1][0])
            final[i] = mine[-1]
        elif i in published:
            out[i] = "lost" if i in ledger.lost else "pending"
        elif log.lane[i] >= 0:
            out[i] = "dropped"
        elif i in log.error:
            out[i] = "refused"
        elif i in ledger.missed:
            out[i] = "missed"
        else:
            out[i] = "not planned"
    return out, final, twice


def counts(fate: np.ndarray) -> dict[str, int]:
    """metrics.json `fates`: every value, in FATES order (0 where none)."""
    c = Counter(fate.tolist())
    return {k: int(c.get(k, 0)) for k in FATES}
