"""BlueSky performance that honours each configuration's declared limits (Table 1).

OpenAP's rotor entries cap speed below the paper's (AMZN 44 m/s, M600 18 m/s) and it
resets every rotor's acceleration limit to 3.5 m/s^2 at each performance update. This
subclass keeps OpenAP for everything else and lets the simulation set per aircraft
the speed range and the acceleration (BlueSky ramps speed at `axmax`), so an
action's speed step really takes the declared time. Import only after `bs.init`.
"""

from __future__ import annotations

import numpy as np
from bluesky.traffic.performance.openap import OpenAP
from bluesky.traffic.performance.perfbase import PerfBase


class DeclaredPerf(OpenAP):
    def __init__(self):
        super().__init__()
        with self.settrafarrays():
            self.declared_axmax = np.array([])  # 0: keep OpenAP's value

    def create(self, n=1):
        super().create(n)
        self.declared_axmax[-n:] = 0.0

    def calc_axmax(self):
        axmax = super().calc_axmax()
        return np.where(self.declared_axmax > 0, self.declared_axmax, axmax)

    def declare(self, index: int, vmin: float, vmax: float, axmax: float) -> None:
        """Speed range (TAS, m/s) and acceleration (m/s^2) of aircraft `index`."""
        self.vmin[index], self.vmax[index] = vmin, vmax
        self.declared_axmax[index] = self.axmax[index] = axmax


def install() -> None:
    """Select DeclaredPerf now and as the default that `bs.sim.reset()` reselects."""
    DeclaredPerf.select()
    PerfBase.setdefault(DeclaredPerf.__name__)

