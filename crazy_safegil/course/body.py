"""The drone's body as the course sees it: the collision sphere, the tilt limit and when touching the floor is a crash.

One home for these constants: the simulator's physics and collision test, the guidance
problem's grown obstacles, the scripted pilot's route and the teleop app's clearance all read
them from here.
"""
from __future__ import annotations

import math

#: Collision radius (m) of a Crazyflie 2.1: half the 92 mm motor-to-motor diagonal plus the propellers.
DRONE_RADIUS_M = 0.06

#: The largest roll/pitch (deg) anything commands: the firmware's and cfclient's attitude limit.
#: The simulator's tilt limit, the guidance's injected angle, the exported policy's clamp and the
#: dataset check's bound on recorded commands are all this one number.
MAX_TILT_DEG = 30.0

#: Vertical speed (m/s, downward) above which touching the floor is an impact, not a landing.
#: geometry.collisions() reports such a contact as a floor impact; the simulator's step keeps the
#: impact velocity for that one step so that the collision check can see it.
FLOOR_IMPACT_SPEED_M_S = 1.0
#: Tilt (rad) above which touching the floor is a crash (the propellers hit the floor).
FLOOR_IMPACT_TILT_RAD = math.radians(45.0)
