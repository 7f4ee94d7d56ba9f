"""Prior scales of the parameter errors: how large a manufacturing or assembly error of each
parameter class plausibly is.  They give eq. 8's regulariser a meaning (a MAP fit with these
standard deviations), split directions into identified / weakly identified / unidentifiable
(a predicted standard deviation above the prior scale means the data say less than the prior),
and gate every written result (an identified error many prior scales large is a mistake in the
input, not a calibration)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .checks import expect_choice, expect_keys, expect_number
from .files import LENGTH_UNITS as MM_PER_UNIT
from .kinematics import BASE_NAMES, TOOL_NAMES, Robot


def mm_per_unit(robot: Robot) -> float:
    """Millimetres per the robot's length unit (an
    InputError naming ``length_unit`` for another)."""
    return MM_PER_UNIT[expect_choice(robot.length_unit, MM_PER_UNIT, field="length_unit")]


ASSUMED_NOISE_MM = (
    0.1  # the paper's probe measurement accuracy (Sect. 4), where no better level is known
)


def assumed_noise(robot: Robot) -> float:
    """ASSUMED_NOISE_MM in the robot's length unit."""
    return ASSUMED_NOISE_MM / mm_per_unit(robot)


@dataclass(frozen=True)
class PriorScales:
    """One standard deviation of a parameter error per class: link lengths (a, d) in mm, the tool
    offset and base placement ("tool") in mm, joint, twist and mounting angles in rad, and a
    modelled joint compliance in rad per N m (its error from the robot file's value, 0 unless the
    file gives one), whatever the file's units."""

    length: float = 2.0
    angle: float = 0.02
    tool: float = 5.0
    compliance: float = 1e-3  # a humanoid's hip; industrial arms' joints: 10-1000 times stiffer

    GEOMETRIC = ("length", "angle", "tool")
    CLASSES = (*GEOMETRIC, "compliance")

    def updated(self, values: dict, *, file=None, line=None, prefix: str = "prior.") -> PriorScales:
        """These scales with the classes in ``values`` replaced (each a positive number)."""
        expect_keys(values, self.CLASSES, prefix=prefix, file=file, line=line)
        return replace(
            self,
            **{
                k: expect_number(
                    v, field=prefix + k, file=file, line=line, minimum=0.0, exclusive_minimum=True
                )
                for k, v in values.items()
            },
        )

    @classmethod
    def for_robot(cls, robot: Robot) -> PriorScales:
        """The defaults with the robot file's ``prior:`` classes (:attr:`Robot.prior`, in the
        robot's length unit and rad) replacing them."""
        to_mm = mm_per_unit(robot)
        given = robot.prior or {}
        return replace(
            cls(), **{k: v * class_factor(k, to_mm=to_mm, to_rad=1.0) for k, v in given.items()}
        )

    def classes_of(self, robot: Robot) -> list[str]:
        """The class of each of ``robot.parameter_names``."""
        mounting = set(TOOL_NAMES + BASE_NAMES[:3])
        compliance = set(robot.compliance_index().tolist())
        return [
            "compliance"
            if k in compliance
            else "tool"
            if name in mounting
            else "length"
            if length
            else "angle"
            for k, (name, length) in enumerate(zip(robot.parameter_names, robot.is_length))
        ]

    def per_parameter(self, robot: Robot) -> np.ndarray:
        """The scale of each parameter in the robot's own units (lengths in its length unit,
        angles in rad, as :attr:`Robot.parameters` holds them)."""
        to_unit = 1.0 / mm_per_unit(robot)
        size = {
            "length": self.length * to_unit,
            "angle": self.angle,
            "tool": self.tool * to_unit,
            "compliance": self.compliance,
        }
        return np.array([size[c] for c in self.classes_of(robot)])


def class_factor(name: str, *, to_mm: float, to_rad: float) -> float:
    """The factor that takes a prior class's scale from a file's or flag's units to
    :class:`PriorScales`' (mm, rad; a compliance is rad per N m in both)."""
    return to_rad if name == "angle" else 1.0 if name == "compliance" else to_mm


def class_unit(name: str) -> str:
    """The unit :class:`PriorScales` holds a class's scale in."""
    return {"angle": "rad", "compliance": "rad/(N m)"}.get(name, "mm")


def prior_ridge(problem, noise: float, scales: PriorScales) -> dict[str, float]:
    """Lambda of the MAP fit, per free parameter of ``problem`` (a :class:`.spec.Problem`):
    noise^2 / prior scale^2 in the problem's scaled unknowns, so that the objective
    0.5 |r|^2 + 0.5 x' Lambda x is noise^2 times the negative log posterior of Gaussian readings
    of standard deviation ``noise`` (the robot's length unit) and Gaussian parameter errors of
    these scales."""
    in_unknowns = scales.per_parameter(problem.robot)[problem.free_index] / problem.param_scale
    return dict(zip(problem.free_names, (noise / in_unknowns) ** 2))
