"""Driver: a discrete-time PI controller on the speed error with feed-forward (seed 1).

Timing of the node coupling: pedals published at step k act on the force the powertrain
publishes at k+1, which the vehicle integrates over the step ending at k+2. The feed-forward
therefore asks for the cycle's acceleration over that interval plus the road load, read ahead on
the cycle as a driver reads a dynamometer screen. The PI term corrects the measured error (speed
of step k-1 against the cycle at k-1) and is converted to force through the effective mass.
A positive force command becomes accelerator travel (fraction of the available traction force),
a negative one brake travel (fraction of the maximum brake force). Anti-windup: the integrator
holds while the pedal it drives is saturated. At standstill with the cycle at rest the driver
holds the brake.
"""

from __future__ import annotations

from ev_sim_ros.model.cycle import Cycle
from ev_sim_ros.model.params import VehicleParams
from ev_sim_ros.model.powertrain import Powertrain
from ev_sim_ros.model.signals import DriverOutput
from ev_sim_ros.model.vehicle_dynamics import VehicleDynamics

LEAD_STEPS = 2
INTEGRAL_LIMIT_M = 5.0


class Driver:
    """PI + feed-forward speed tracker for one cycle."""

    def __init__(self, vehicle: VehicleParams, cycle: Cycle, *, wind_mps: float | None = None) -> None:
        self.p = vehicle.driver
        self.cycle = cycle
        self.dt_s = cycle.step_s
        # the driver's knowledge of the car: its road load, mass and pedal authority
        self._body = VehicleDynamics(vehicle, cycle, wind_mps=wind_mps, dt_s=cycle.step_s)
        self._pt = Powertrain(vehicle, dt_s=cycle.step_s)
        self.max_brake_force_n = vehicle.body.max_brake_force_n
        self.integral_m = 0.0

    def target_mps(self, k: int) -> float:
        """Cycle speed at step ``k`` (held after the end)."""
        v = self.cycle.speed_mps
        return float(v[min(max(k, 0), len(v) - 1)])

    def initial(self) -> DriverOutput:
        """Step 0: brake held at rest, target = first cycle sample."""
        return DriverOutput(0.0, self.p.standstill_brake_pedal, self.target_mps(0), self.cycle.n_steps <= 1)

    def step(self, k: int, speed_mps: float) -> DriverOutput:
        """Pedals at step ``k`` from the vehicle speed published at step k-1."""
        p, dt = self.p, self.dt_s
        target = self.target_mps(k)
        end = k >= self.cycle.n_steps - 1
        v_a, v_b = self.target_mps(k + LEAD_STEPS - 1), self.target_mps(k + LEAD_STEPS)
        if v_a <= 0.0 and v_b <= 0.0 and speed_mps <= 0.05:
            self.integral_m = 0.0
            return DriverOutput(0.0, p.standstill_brake_pedal, target, end)
        error = self.target_mps(k - 1) - speed_mps
        force = self._body.effective_mass_kg * (p.kp_per_s * error + p.ki_per_s2 * self.integral_m)
        if p.feedforward:
            v_mid = 0.5 * (v_a + v_b)
            grade = self._body.grade_rad(k + LEAD_STEPS)
            force += self._body.effective_mass_kg * (v_b - v_a) / dt
            force += self._body.road_load_n(v_mid, grade) if v_mid > 0.0 else 0.0
        accel_pedal = brake_pedal = 0.0
        saturated = False
        if force >= 0.0:
            f_max = self._pt.max_traction_force_n(speed_mps)
            accel_pedal = min(1.0, force / f_max) if f_max > 0.0 else 0.0
            saturated = accel_pedal >= 1.0 and error > 0.0
        else:
            brake_pedal = min(1.0, -force / self.max_brake_force_n)
            saturated = brake_pedal >= 1.0 and error < 0.0
        if not saturated:
            self.integral_m = min(INTEGRAL_LIMIT_M, max(-INTEGRAL_LIMIT_M, self.integral_m + error * dt))
        return DriverOutput(accel_pedal, brake_pedal, target, end)
