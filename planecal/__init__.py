"""planecal: robot kinematic calibration from plane constraints (Zhong & Lewis, ICRA 1995).

The public API, for scripts and notebooks (the ``planecal`` command line is built on the same
functions)::

    import planecal
    robot = planecal.load_robot("puma560-paper")          # a robot.yaml path or a built-in name
    planes = planecal.load_planes("planes.yaml")
    touches = planecal.load_touches("touches.csv", robot, planes)
    calibration = planecal.calibrate(robot, planes, touches, solver="lm")
    tips = planecal.predict(calibration.result.robot, touches.q)   # (m, 3), robot's length unit
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

import numpy as np

from planecal.calibration.flow import calibrate
from planecal.models.data import JointColumns, PlaneSet, TouchSet, load_planes
from planecal.models.data import load_touches as _load_touches
from planecal.models.kinematics import Robot, forward_kinematics
from planecal.models.problem import build_problem
from planecal.models.robots import load_robot, save_robot

try:
    __version__ = version("planecal")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"


def load_touches(path, robot: Robot, planes: PlaneSet | None = None) -> TouchSet:
    """Read ``touches.csv`` for ``robot`` (its joint names or q1..qN; angles in its unit unless the
    file declares its own), checking the plane labels against ``planes`` where given."""
    return _load_touches(
        path, n_joints=robot.n_joints, planes=planes, columns=JointColumns.of(robot)
    )


def predict(robot: Robot, q) -> np.ndarray:
    """Tip positions (m, 3) of ``robot`` for joint readings ``q`` (m, n) in radians."""
    return forward_kinematics(robot, np.atleast_2d(np.asarray(q, dtype=float)))


__all__ = [
    "__version__",
    "build_problem",
    "calibrate",
    "load_planes",
    "load_robot",
    "load_touches",
    "predict",
    "save_robot",
]
