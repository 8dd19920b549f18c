"""Equivalent-circuit cell: OCV(SOC, T) + R0 + one RC pair, with Arrhenius resistance.

Sign convention (as sensor_msgs/BatteryState): current is positive while charging, so the terminal
voltage is ``V = OCV + V_rc + R0 * I`` and the RC voltage relaxes towards ``R1 * I``.
The functions take numpy arrays of any shape, one entry per cell.
"""

from __future__ import annotations

import math

import numpy as np

from ev_sim_ros.model.params import CellParams

KELVIN = 273.15


class CellModel:
    """Vectorised cell equations for one cell type."""

    def __init__(self, p: CellParams) -> None:
        self.p = p
        self._soc = np.asarray(p.ocv_soc, dtype=float)
        self._ocv = np.asarray(p.ocv_v, dtype=float)
        self._slope0 = (self._ocv[1] - self._ocv[0]) / (self._soc[1] - self._soc[0])
        self._inv_tref = 1.0 / (p.reference_temp_c + KELVIN)

    def ocv_v(self, soc: np.ndarray, temp_c: np.ndarray) -> np.ndarray:
        """Open-circuit voltage; the table is extended linearly below SOC 0 so the cut-off binds."""
        v = np.interp(soc, self._soc, self._ocv)
        low = soc < 0.0
        if low.any():
            v = np.where(low, self._ocv[0] + self._slope0 * soc, v)
        return v + self.p.entropic_coefficient_v_per_k * (temp_c - self.p.reference_temp_c)

    def temperature_factor(self, temp_c: np.ndarray) -> np.ndarray:
        """Arrhenius factor of R0 and R1 relative to the reference temperature."""
        return np.exp(self.p.arrhenius_temperature_k * (1.0 / (temp_c + KELVIN) - self._inv_tref))

    def rc_decay(self, dt_s: float) -> float:
        """exp(-dt / tau1): exact update factor of the RC pair over one step."""
        return math.exp(-dt_s / self.p.tau1_s)
