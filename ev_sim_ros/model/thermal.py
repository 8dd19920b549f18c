"""Pack thermal model: per-cell heat, a coolant loop, ambient exchange and seed 1's 30-40 degC controller.

Each cell exchanges heat with the coolant plate and, through the enclosure, with ambient air. The
coolant node takes the heater's or chiller's heat. The controller (seed 1 Fig. 2) is a state
machine over the cell temperatures with hysteresis: HEATING below ``heat_on_below_c`` until the
coldest cell passes ``heat_off_above_c``, COOLING above ``cool_on_above_c`` until the hottest cell
falls to ``cool_off_below_c``, OFF in between. Its electrical draw loads the pack.
"""

from __future__ import annotations

import numpy as np

from ev_sim_ros.model.params import CellParams, ThermalParams

OFF, HEATING, COOLING = 'off', 'heating', 'cooling'
COOLANT_BAND_K = 5.0  # estimate: modulation band of PTC heaters and chillers below their cut-out


class ThermalSystem:
    """Cell temperatures (array), coolant temperature and the heat/cool state machine."""

    def __init__(self, p: ThermalParams, cell: CellParams, shape: tuple[int, int], cells_per_entry: int,
                 temp0_c: float) -> None:
        self.p = p
        self.cell_heat_capacity_j_per_k = cell.mass_kg * cell.specific_heat_j_per_kgk
        self.cells_per_entry = cells_per_entry
        self.n_entries = shape[0] * shape[1]
        self.temp_c = np.full(shape, float(temp0_c))
        self.coolant_temp_c = float(temp0_c)
        self.mode = OFF
        self._summarise()
        self._update_mode()

    def _summarise(self) -> None:
        t = self.temp_c
        self.temp_min_c = float(t.min())
        self.temp_max_c = float(t.max())
        self._temp_sum = float(t.sum())
        self.temp_mean_c = self._temp_sum / self.n_entries

    def _hvac_heat_w(self) -> float:
        """Heat into the coolant (W, negative when cooling).

        The heater/chiller is modulated down over the last ``COOLANT_BAND_K`` before its coolant
        cut-out, so it settles instead of chattering.
        """
        p = self.p
        if self.mode == HEATING:
            share = (p.coolant_max_temp_c - self.coolant_temp_c) / COOLANT_BAND_K
            return p.heater_power_w * min(1.0, max(0.0, share))
        if self.mode == COOLING:
            share = (self.coolant_temp_c - p.coolant_min_temp_c) / COOLANT_BAND_K
            return -p.cooler_power_w * min(1.0, max(0.0, share))
        return 0.0

    def electrical_power_w(self) -> float:
        """Electrical draw for the coming step, fixed at its start by the mode and the coolant."""
        p = self.p
        heat = self._hvac_heat_w()
        if self.mode == HEATING:
            return heat + p.pump_power_w  # resistive heater: electrical = heat
        if self.mode == COOLING:
            return -heat / p.cooler_cop + p.pump_power_w
        return 0.0

    def step(self, cell_heat_w: np.ndarray, ambient_c: float, dt_s: float) -> None:
        """Advance temperatures one step (explicit Euler; time constants are minutes) and the mode.

        Per cell: C dT/dt = q - G_c (T - T_coolant) - G_a (T - T_ambient);
        coolant: C_c dT_c/dt = Q_hvac + sum over cells of G_c (T - T_coolant).
        """
        p = self.p
        g_c, g_a = p.cell_coolant_conductance_w_per_k, p.cell_ambient_conductance_w_per_k
        t_cool = self.coolant_temp_c
        to_coolant_w = g_c * (self._temp_sum - self.n_entries * t_cool) * self.cells_per_entry
        gain = dt_s / self.cell_heat_capacity_j_per_k
        inflow_w = g_c * t_cool + g_a * ambient_c
        self.temp_c = self.temp_c * (1.0 - gain * (g_c + g_a)) + gain * (cell_heat_w + inflow_w)
        coolant_w = self._hvac_heat_w() + to_coolant_w
        self.coolant_temp_c = t_cool + dt_s * coolant_w / p.coolant_heat_capacity_j_per_k
        self._summarise()
        self._update_mode()

    def _update_mode(self) -> None:
        p = self.p
        t_min, t_max = self.temp_min_c, self.temp_max_c
        if self.mode == OFF:
            if t_min < p.heat_on_below_c:
                self.mode = HEATING
            elif t_max > p.cool_on_above_c:
                self.mode = COOLING
        elif self.mode == HEATING:
            if t_max > p.cool_on_above_c:
                self.mode = COOLING
            elif t_min >= p.heat_off_above_c:
                self.mode = OFF
        elif self.mode == COOLING:
            if t_min < p.heat_on_below_c:
                self.mode = HEATING
            elif t_max <= p.cool_off_below_c:
                self.mode = OFF
