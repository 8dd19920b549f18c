"""The "BMS software under test": a coulomb-counting SOC estimator, as a downstream team writes it.

It knows only what a real BMS knows: the pack's usable capacity and the measured pack current
(A, negative while discharging, as on sensor_msgs/BatteryState), integrated over time.
"""

from __future__ import annotations

import numpy as np


class CoulombCounter:
    """SOC(t) = SOC0 + (1 / 3600 C) * integral of I dt, current held over each sample interval."""

    def __init__(self, capacity_ah: float, soc0: float) -> None:
        self.capacity_ah = float(capacity_ah)
        self.soc = float(soc0)
        self._last: tuple[float, float] | None = None  # (time_s, current_a)

    def update(self, time_s: float, current_a: float) -> float:
        """Take one current sample; return the SOC estimate at ``time_s``."""
        if self._last is not None:
            t0, i0 = self._last
            self.soc += i0 * (time_s - t0) / (3600.0 * self.capacity_ah)
        self._last = (time_s, current_a)
        return self.soc

    def run(self, time_s: np.ndarray, current_a: np.ndarray) -> np.ndarray:
        """SOC estimate at every current sample."""
        return np.array([self.update(t, i) for t, i in zip(time_s, current_a, strict=True)])
