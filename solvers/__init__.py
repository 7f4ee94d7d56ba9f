"""Interchangeable back-ends on the common problem spec; ``available()`` lists the installed ones."""

from importlib import import_module

from .base import (
    DEFAULT_SOLVER,
    REGISTRY,
    Outcome,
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
    "REGISTRY",
    "Outcome",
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
