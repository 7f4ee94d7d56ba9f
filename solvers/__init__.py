"""Interchangeable back-ends on the common problem spec; ``available()`` lists the installed ones.

The built-in back-ends are the modules of BACKEND_MODULES; a separate package adds its own
through the ``planecal.solvers`` entry-point group (PLUGIN_GROUP), loaded by :data:`REGISTRY`
only when its name is looked up or every back-end is listed (see docs/backends.md).
"""

from importlib import import_module

from .base import (
    DEFAULT_SOLVER,
    PLUGIN_GROUP,
    REGISTRY,
    Outcome,
    PluginError,
    Result,
    Solver,
    SolverError,
    Status,
    UnknownOptionError,
    UnknownSolverError,
    UnsupportedProblemError,
    available,
    get_solver,
    register,
)

# each module registers its back-end on import; its heavy imports are lazy
BACKEND_MODULES = ("huber", "hopfield", "ipopt", "lm", "lstsq", "osqp_")
for _module in BACKEND_MODULES:
    import_module(f"{__name__}.{_module}")

__all__ = [
    "DEFAULT_SOLVER",
    "PLUGIN_GROUP",
    "REGISTRY",
    "Outcome",
    "PluginError",
    "Result",
    "Solver",
    "SolverError",
    "Status",
    "UnknownOptionError",
    "UnknownSolverError",
    "UnsupportedProblemError",
    "available",
    "get_solver",
    "register",
]
