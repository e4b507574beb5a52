"""crazy_safegil: SAFE-GIL (safety-guided imitation learning) for the Crazyflie 2.1.

Data flows one way, and the packages follow it:
reach (HJI value functions) -> guidance -> teleop / collection -> dataset -> training
-> export -> firmware. The simulator (crazy_safegil.sim) sits beneath cflib and knows
nothing of SAFE-GIL.
"""

__version__ = "0.1.0"
