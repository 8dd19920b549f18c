"""ev_sim_ros: an EV battery-management bus emulator for ROS 2 Jazzy.

The physics lives in :mod:`ev_sim_ros.model` (numpy only, no ROS import); the ROS 2 nodes in
:mod:`ev_sim_ros.nodes` are thin shells around it, and :mod:`ev_sim_ros.engine` runs the same model
in-process for batch work.
"""

__version__ = '0.1.0'
