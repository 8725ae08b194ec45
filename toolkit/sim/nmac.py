"""Near mid-air collisions: a pair closer than both declared thresholds (sim settings).

Checked every simulation step, not only at decisions, so a fast pass is not missed. An
event is the entry of a pair into NMAC; the pair counts again only after it has been
apart, so a long close encounter is one NMAC, not one per step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class NmacEvent:
    time_s: float
    agents: tuple[str, str]       # sorted ids
    policies: tuple[str, str]     # each agent's policy name, same order
    distance_m: float
    vertical_m: float
    forensics: dict[str, Any] = field(default_factory=dict, compare=False)   # toolkit.sim.forensics

    def with_forensics(self, detail: dict[str, Any]) -> "NmacEvent":
        return replace(self, forensics=detail)

    def to_dict(self) -> dict:
        out = asdict(self)
        out.update(out.pop("forensics"))
        return out


class NmacMonitor:
    def __init__(self, horizontal_m: float, vertical_m: float):
        self.horizontal_m, self.vertical_m = horizontal_m, vertical_m
        self._inside: set[tuple[str, str]] = set()

    def update(self, time_s: float, ids: list[str], dist: np.ndarray, alt: np.ndarray,
               policy_of: dict[str, str]) -> list[NmacEvent]:
        """`dist`: (n, n) horizontal distances of the drones `ids`, `alt` their altitudes."""
        dz = np.abs(alt[:, None] - alt[None, :])
        close = np.triu((dist < self.horizontal_m) & (dz < self.vertical_m), k=1)
        now = set()
        events = []
        for i, j in zip(*np.nonzero(close)):
            pair = tuple(sorted((ids[i], ids[j])))
            now.add(pair)
            if pair not in self._inside:
                events.append(NmacEvent(time_s, pair, (policy_of[pair[0]], policy_of[pair[1]]),
                                        float(dist[i, j]), float(dz[i, j])))
        self._inside = now
        return events
