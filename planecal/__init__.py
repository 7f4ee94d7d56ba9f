"""planecal: robot kinematic calibration from plane constraints (Zhong & Lewis, ICRA 1995).

The public API, for scripts and notebooks; every ``planecal`` command is a thin layer over one of
these functions (docs/api.md walks a session)::

    import planecal
    robot = planecal.load_robot("puma560-paper")          # a robot.yaml path or a built-in name
    planes = planecal.load_planes("planes.yaml")
    touches = planecal.load_touches("touches.csv", robot, planes)
    calibration = planecal.calibrate(robot, planes, touches)
    print(calibration.summary())
    tips = planecal.predict(calibration.robot, touches.q)   # (m, 3), robot's length unit

The names load on first use (a module ``__getattr__``), so ``import planecal`` and the command
line stay light: the back-ends' libraries (torch, cvxpy, casadi) load only when a back-end that
needs them runs.

Examples
--------
>>> import planecal
>>> robot = planecal.load_robot("planar3")
>>> robot.n_joints, robot.parameter_names[:4]
(3, ['a1', 'd1', 'alpha1', 'theta1'])
>>> planecal.predict(robot, [0.0, 0.0, 0.0]).round(6).tolist()
[[850.0, 0.0, 0.0]]
"""

from __future__ import annotations

import importlib
from types import FunctionType
from typing import TYPE_CHECKING

from planecal._version import VERSION as __version__

# Each public name and the module that defines it.
_EXPORTS = {
    "Calibration": "planecal.calibration.record",
    "InputError": "planecal.models.errors",
    "PlaneSet": "planecal.models.data",
    "PlanecalError": "planecal.models.errors",
    "Problem": "planecal.models.problem",
    "Result": "planecal.solvers.base",
    "Robot": "planecal.models.kinematics",
    "Status": "planecal.solvers.base",
    "TouchSet": "planecal.models.data",
    "build_problem": "planecal.models.build",
    "calibrate": "planecal.calibration.flow",
    "export_urdf": "planecal.api",
    "identifiability": "planecal.api",
    "import_urdf": "planecal.api",
    "load_planes": "planecal.models.data",
    "load_robot": "planecal.models.robots",
    "load_touches": "planecal.models.data",
    "plan": "planecal.api",
    "predict": "planecal.api",
    "predict_touches": "planecal.api",
    "run_experiment": "planecal.experiments.runner",
    "save_robot": "planecal.models.robots",
    "simulate": "planecal.api",
}

__all__ = [
    "__version__",
    "Calibration",
    "InputError",
    "PlaneSet",
    "PlanecalError",
    "Problem",
    "Result",
    "Robot",
    "Status",
    "TouchSet",
    "build_problem",
    "calibrate",
    "export_urdf",
    "identifiability",
    "import_urdf",
    "load_planes",
    "load_robot",
    "load_touches",
    "plan",
    "predict",
    "predict_touches",
    "run_experiment",
    "save_robot",
    "simulate",
]

if TYPE_CHECKING:  # the names as static analysis and editors see them
    from planecal.api import (
        export_urdf,
        identifiability,
        import_urdf,
        plan,
        predict,
        predict_touches,
        simulate,
    )
    from planecal.calibration.flow import calibrate
    from planecal.calibration.record import Calibration
    from planecal.experiments.runner import run_experiment
    from planecal.models.build import build_problem
    from planecal.models.data import PlaneSet, TouchSet, load_planes, load_touches
    from planecal.models.errors import InputError, PlanecalError
    from planecal.models.kinematics import Robot
    from planecal.models.problem import Problem
    from planecal.models.robots import load_robot, save_robot
    from planecal.solvers.base import Result, Status


def __getattr__(name: str):
    """A public name, imported from its module on first use and kept; a function runs under
    :func:`planecal.threads.planecal_blas` (BLAS on one thread during the call, the
    caller's setting restored after it)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'planecal' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    if isinstance(value, FunctionType):
        from planecal.threads import under_planecal_blas

        value = under_planecal_blas(value, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
