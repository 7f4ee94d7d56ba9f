"""What a calibration run produced (:class:`Calibration`): its inputs, the problem solved, the
result and how the model was chosen, which the report, the advice and the diagnostics read."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from planecal.calibration.map_fit import NoiseLevel
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.identifiability import Classification, IdentifiabilityReport, WeakParameter
from planecal.models.kinematics import Robot
from planecal.models.parallel_axes import HayatiJoint
from planecal.models.priors import PriorScales
from planecal.models.problem import Problem
from planecal.solvers import Result, Solver

if TYPE_CHECKING:
    from planecal.calibration.gate import Plausibility
    from planecal.calibration.model_choice import Selection
    from planecal.calibration.second_start import Starts


@dataclass
class Calibration:
    """Everything a calibration run produced: inputs (``robot`` with Hayati's beta where the
    joints needed it), the problem solved, the result, how the model was chosen, and its
    three-way identifiability (the classification of the solved problem's directions at
    ``judged_noise``)."""

    robot: Robot
    planes: PlaneSet
    touches: TouchSet
    problem: Problem
    problem_all: Problem
    identifiability: IdentifiabilityReport
    solver: Solver
    result: Result
    sources: dict[str, str]
    noise: NoiseLevel | None = None  # the noise level a MAP fit weighted its prior with
    selection: Selection | None = (
        None  # the cross-validated choice of the model, where one was made
    )
    plausibility: Plausibility | None = (
        None  # the gate's verdict (failed only with --accept-implausible)
    )
    starts: Starts | None = (
        None  # the minima from the nominal and a second start, where both were tried
    )
    hayati: list[HayatiJoint] = field(default_factory=list)  # links switched to Hayati's beta
    weak: list[WeakParameter] = field(default_factory=list)  # held at nominal as weakly identified
    classification: Classification | None = None  # the solved problem's directions, three ways
    judged_noise: NoiseLevel | None = None  # the noise level they were judged at
    prior_scales: PriorScales = field(default_factory=PriorScales)
