"""A simulated Crazyflie 2.1 (Flow deck v2, 8-zone ToF row) beneath cflib. Knows nothing of SAFE-GIL."""
