"""Kinematic models, robot and touch files, the common problem spec, the probing simulator and
identifiability analysis."""

from .build import build_problem
from .data import Gauge, PlaneSet, PlaneSpec, TouchSet, load_joints, load_planes, load_touches
from .errors import InputError, PlanecalError
from .formulations import FORMULATIONS
from .kinematics import Robot, forward_kinematics, make_robot, tip_jacobian
from .problem import Problem
from .robots import builtin_robots, load_robot, save_robot

__all__ = [
    "FORMULATIONS",
    "Gauge",
    "InputError",
    "PlaneSet",
    "PlaneSpec",
    "PlanecalError",
    "Problem",
    "Robot",
    "TouchSet",
    "build_problem",
    "builtin_robots",
    "forward_kinematics",
    "load_joints",
    "load_planes",
    "load_robot",
    "load_touches",
    "make_robot",
    "save_robot",
    "tip_jacobian",
]
