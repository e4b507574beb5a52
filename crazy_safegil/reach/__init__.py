"""Grid Hamilton-Jacobi reachability (avoid HJI-VI) in torch, parameter-conditioned on dbar.

Modules, one idea each:
    grid     Grid: bounds, points per axis, periodic axes (end point excluded)
    systems  System interface, control-affine / injected-input bases, the built-in
             systems (dubins, taxi, crazyflie, double-integrator, drift)
    sets     failure functions: Circle/Cylinder, Box, HalfPlane, Union,
             Intersection, Complement, Grown (JSON round trip)
    solver   solve(): ENO2/WENO5 + Lax-Friedrichs + TVD RK, run to convergence,
             dbar levels batched
    query    ValueFunction: value, gradient, d*(x; dbar), safe control (clamped, no NaN)
    io       save()/load() of .npz value files (no pickle, checked on load)
    compute  names -> ValueFunction with meta (what `safegil reach` runs; the named domains
             are crazy_safegil.course.domains)
    options  the solver's named choices (schemes, integrators, ...), without torch, for the CLI
    plot     BRT slice with d* arrows
    cli      `safegil reach`, `safegil reach-plot`
"""
import importlib

# name -> its module. Imported when first used (PEP 562), not with the package: importing
# crazy_safegil.reach.cli (for `safegil reach --help`) must not pay for torch.
_EXPORTS = {"Grid": "grid", "ValueFunction": "query", "Solution": "solver", "SolverSettings": "solver",
            "solve": "solver", "System": "systems", "make_system": "systems"}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
