"""The physics core: numpy only, no ROS import.

One file per subsystem: :mod:`.driver`, :mod:`.powertrain`, :mod:`.vehicle_dynamics`,
:mod:`.battery_pack` (with :mod:`.cell`, :mod:`.thermal`, :mod:`.aging`). Parameters come from
:mod:`.params` (vehicle YAML files), cycles from :mod:`.cycle`. Every subsystem has
``initial()`` (its published output at step 0) and ``step(...)`` (advance one 0.1 s step using the
other subsystems' outputs of the previous step), the exact coupling the ROS nodes use.
"""

from ev_sim_ros.model.cycle import Cycle, load_cycle
from ev_sim_ros.model.params import VehicleParams, load_vehicle

__all__ = ['Cycle', 'VehicleParams', 'load_cycle', 'load_vehicle']
