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
        self._arrhenius_ref = p.arrhenius_temperature_k / (p.reference_temp_c + KELVIN)

    def ocv_v(self, soc: np.ndarray, temp_c: np.ndarray, extrapolate: bool = True) -> np.ndarray:
        """Open-circuit voltage; below SOC 0 the table is extended linearly so the cut-off binds.

        ``extrapolate=False`` skips that check when the caller knows no SOC is negative.
        """
        v = np.interp(soc, self._soc, self._ocv)
        if extrapolate:
            v = np.where(soc < 0.0, self._ocv[0] + self._slope0 * soc, v)
        return v + self.p.entropic_coefficient_v_per_k * (temp_c - self.p.reference_temp_c)

    def temperature_factor(self, temp_c: np.ndarray) -> np.ndarray:
        """Arrhenius factor of R0 and R1 relative to the reference temperature."""
        return np.exp((self.p.arrhenius_temperature_k / (temp_c + KELVIN)) - self._arrhenius_ref)

    def rc_decay(self, dt_s: float) -> float:
        """exp(-dt / tau1): exact update factor of the RC pair over one step."""
        return math.exp(-dt_s / self.p.tau1_s)
