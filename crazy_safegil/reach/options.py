"""The solver's named numerical choices, without torch: `safegil reach --help` lists them (the solver,
crazy_safegil/reach/solver.py, uses them)."""
from __future__ import annotations

SCHEMES = ("first", "eno2", "weno3", "weno5")
INTEGRATORS = {"rk1": ((0.0, 1.0),), "rk2": ((0.0, 1.0), (0.5, 0.5)),
               "rk3": ((0.0, 1.0), (0.75, 0.25), (1.0 / 3.0, 2.0 / 3.0))}
# The numerical Hamiltonian: Lax-Friedrichs with a global or per-point coefficient, or Godunov's
# exact upwind flux for systems whose H splits per axis (System.separable_hamiltonian).
DISSIPATIONS = ("global", "local", "godunov")
BOUNDARIES = ("extrapolate", "away-from-zero", "constant")
