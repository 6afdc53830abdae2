"""Synthetic underwater world with ground truth (``dino-explorer sim world``).

``World(seed, minutes, scenario, width, height, fps)`` renders a dive over a procedurally
textured seabed (sand, gravel, shell beds, reef) seen by a forward-tilted down-looking camera on
a vehicle whose pose follows simple kinematics, with underwater optics, scripted events in the
paper's three categories and scripted distractor maneuvers.

Conventions (see :mod:`dino_explorer.sim.world.camera` and :mod:`dino_explorer.sim.world.kinematics`): world frame NED
(x north, y east, z/depth down, metres); body frame x forward, y starboard, z down; attitude
ZYX Euler (roll, pitch, yaw) in radians, yaw positive clockwise seen from above (north ->
east), pitch positive nose up, roll positive starboard down. ``Pose.vx/vy/vz`` are NED
world-frame velocities (as MAVLink LOCAL_POSITION_NED); ``rollspeed/pitchspeed/yawspeed`` are
body-frame angular rates (as MAVLink ATTITUDE). Image: top of the frame looks ahead, image right
is starboard; a positive yaw rate moves the scene to the left and rotates it counter-clockwise.
"""

from dino_explorer.sim.world.kinematics import Pose
from dino_explorer.sim.world.scenario import Scenario, load_scenario
from dino_explorer.sim.world.world import World

__all__ = ["Pose", "Scenario", "World", "load_scenario"]
