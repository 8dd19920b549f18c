"""Aging: the input state of health scales capacity (seed 1 eq. 1) and raises resistance.

SOH = C_actual / C_nominal, so the actual capacity is exactly SOH x nominal. Resistance grows
linearly with the capacity lost, R = R_new * (1 + g * (1 - SOH)); the vehicle file gives g with its
source (for NMC, +50 % at SOH 0.8 is the magnitude Schmalstieg et al. 2014 report).
"""

from __future__ import annotations


def check_soh(soh: float) -> float:
    """Validate an SOH value (fraction of nominal capacity)."""
    if not 0.5 <= soh <= 1.0:
        from ev_sim_ros.errors import ConfigError

        raise ConfigError(f'soh {soh} is out of range: give a fraction between 0.5 and 1.0 (e.g. 0.95)')
    return float(soh)


def actual_capacity_ah(nominal_ah: float, soh: float) -> float:
    """Seed 1 eq. 1: C_actual = SOH x C_nominal."""
    return check_soh(soh) * nominal_ah


def resistance_factor(soh: float, growth_per_soh_loss: float) -> float:
    """Multiplier of the new cell's resistances at this SOH."""
    return 1.0 + growth_per_soh_loss * (1.0 - check_soh(soh))
