"""Longitudinal vehicle dynamics with wind, rolling resistance, grade and rotating masses.

    m_eff dv/dt = F_traction - F_aero(v + v_wind) - F_roll - F_grade - F_brake

``m_eff`` adds the wheels' and the motor rotor's inertia reflected through the gear. Forces from
the powertrain are held over the step; the ODE is integrated with classical RK4 (with a fine
fallback where the vehicle comes to rest inside the step). Speed is never negative: at rest, the
vehicle holds while brakes and rolling resistance can resist the net drive force.
"""

from __future__ import annotations

import math

from ev_sim_ros.model.cycle import Cycle
from ev_sim_ros.model.params import VehicleParams
from ev_sim_ros.model.signals import VehicleOutput

GRAVITY_MPS2 = 9.80665  # standard gravity (CGPM 1901)
STOP_SUBSTEPS = 20


class VehicleDynamics:
    """Vehicle body state; ``step`` applies the previous step's traction and brake forces."""

    def __init__(self, vehicle: VehicleParams, cycle: Cycle | None = None, *, wind_mps: float | None = None,
                 dt_s: float = 0.1, speed0_mps: float = 0.0) -> None:
        b = vehicle.body
        self.dt_s = dt_s
        self.mass_kg = b.mass_kg
        inertia = b.wheel_inertia_kgm2 + vehicle.motor.rotor_inertia_kgm2 * vehicle.drivetrain.gear_ratio ** 2
        self.effective_mass_kg = b.mass_kg + inertia / b.wheel_radius_m ** 2
        self.aero_n_per_mps2 = 0.5 * b.air_density_kgpm3 * b.drag_coefficient * b.frontal_area_m2
        self.crr = b.rolling_resistance
        self.wind_mps = vehicle.environment.wind_speed_mps if wind_mps is None else float(wind_mps)
        self.grade_pct = cycle.grade_pct if cycle is not None else None
        self.speed_mps = float(speed0_mps)
        self.distance_m = 0.0
        self.wheel_work_j = 0.0
        self.k = 0

    def grade_rad(self, k: int) -> float:
        """Road grade angle over the step ending at index ``k`` (mean of its two samples)."""
        g = self.grade_pct
        if g is None or len(g) == 0:
            return 0.0
        k1 = min(k, len(g) - 1)
        k0 = max(k1 - 1, 0)
        return math.atan(0.005 * (g[k0] + g[k1]))

    def road_load_n(self, speed_mps: float, grade_rad: float = 0.0) -> float:
        """Resistance at a speed > 0: aero with head-wind, rolling, grade."""
        u = speed_mps + self.wind_mps
        weight = self.mass_kg * GRAVITY_MPS2
        grade_n = weight * (self.crr * math.cos(grade_rad) + math.sin(grade_rad))
        return self.aero_n_per_mps2 * u * abs(u) + grade_n

    def initial(self) -> VehicleOutput:
        """At rest at the start of the route (step 0)."""
        return VehicleOutput(self.speed_mps, 0.0, 0.0, 0.0)

    def step(self, traction_force_n: float, brake_force_n: float, k: int | None = None) -> VehicleOutput:
        """Advance to step ``k`` (default: the next one) under forces held constant over the step."""
        self.k = self.k + 1 if k is None else int(k)
        dt = self.dt_s
        theta = self.grade_rad(self.k)
        m_eff = self.effective_mass_kg
        v0 = self.speed_mps
        fb = abs(brake_force_n)
        weight_along = self.mass_kg * GRAVITY_MPS2 * math.sin(theta)
        roll = self.crr * self.mass_kg * GRAVITY_MPS2 * math.cos(theta)
        if v0 <= 0.0 and traction_force_n - weight_along <= fb + roll:
            self.speed_mps = 0.0  # standstill holds
            return VehicleOutput(0.0, self.distance_m, (0.0 - v0) / dt, self.wheel_work_j)

        def accel(v: float) -> float:
            u = v + self.wind_mps
            return (traction_force_n - self.aero_n_per_mps2 * u * abs(u) - roll - weight_along - fb) / m_eff

        a1 = accel(v0)
        a2 = accel(v0 + 0.5 * dt * a1)
        a3 = accel(v0 + 0.5 * dt * a2)
        a4 = accel(v0 + dt * a3)
        v1 = v0 + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        vs = (v0, v0 + 0.5 * dt * a1, v0 + 0.5 * dt * a2, v0 + dt * a3)
        if v1 < 0.0 or min(vs) < 0.0:
            v1, dist = self._stop_within_step(v0, accel)
        else:
            dist = dt / 6.0 * (vs[0] + 2.0 * vs[1] + 2.0 * vs[2] + vs[3])
        self.speed_mps = v1
        self.distance_m += dist
        self.wheel_work_j += traction_force_n * dist
        return VehicleOutput(v1, self.distance_m, (v1 - v0) / dt, self.wheel_work_j)

    def _stop_within_step(self, v0: float, accel) -> tuple[float, float]:
        """Fine explicit substeps that end at rest once speed reaches zero."""
        h = self.dt_s / STOP_SUBSTEPS
        v, dist = v0, 0.0
        for _ in range(STOP_SUBSTEPS):
            v_next = v + h * accel(v)
            if v_next <= 0.0:
                a = accel(v)
                dist += v * v / (-2.0 * a) if a < 0.0 else 0.0
                return 0.0, dist
            dist += 0.5 * h * (v + v_next)
            v = v_next
        return v, dist
