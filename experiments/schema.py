"""The data an experiment config describes (see :mod:`.config` for the file and its loading):
the scalar fields and their bounds, the back-ends, the settings, the trials and the report."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planecal.experiments.runs import SETTING_COLUMNS
from planecal.models.data import MIN_TOUCHES_PER_PLANE, Gauge
from planecal.models.design import DESIGNS
from planecal.models.formulations import FORMULATIONS
from planecal.models.kinematics import Robot
from planecal.models.robots import robot_to_dict
from planecal.models.simulate import SimulatedPlane, SimulationSpec
from planecal.solvers.base import REGISTRY, Solver, installed

FREE_CHOICES = ("identifiable", "all")
TABLES = ("accuracy", "efficiency", "noise", "runtime", "parameters", "table3")
FIGURES = ("fig3", "fig4", "accuracy_vs_noise", "accuracy_by_setting", "runtime_vs_touches")
DEFAULT_PLANES = (
    {"label": "X", "normal": [1.0, 0.0, 0.0], "offset": 500.0},
    {"label": "Y", "normal": [0.0, 1.0, 0.0], "offset": 500.0},
    {"label": "Z", "normal": [0.0, 0.0, 1.0], "offset": 0.0},
)


@dataclass(frozen=True)
class Field:
    """A scalar field's type, default and allowed values."""

    kind: type  # int, float or str
    default: Any
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None
    exclusive_minimum: bool = False


# The scalar fields: each may be swept.  Their names are the runs.csv setting columns.
SCALARS: dict[str, Field] = {
    "robot": Field(str, "puma560-paper"),
    "plane_count": Field(int, None, minimum=1),
    "touches_per_plane": Field(int, 40, minimum=MIN_TOUCHES_PER_PLANE),
    "test_touches_per_plane": Field(int, 0, minimum=0),
    "test_configurations": Field(int, 200, minimum=1),
    "length_error": Field(float, 2.0, minimum=0.0),
    "angle_error": Field(float, 0.02, minimum=0.0),
    "formulation": Field(str, "point-to-plane", choices=FORMULATIONS),
    "free": Field(str, "identifiable", choices=FREE_CHOICES),
    "ridge": Field(float, 0.0, minimum=0.0),
    "design": Field(str, "random", choices=DESIGNS),
    "noise.encoder": Field(float, 0.0, minimum=0.0),
    "noise.probe_step": Field(float, 1.0, minimum=0.0, exclusive_minimum=True),
    "noise.probe_repeatability": Field(float, 0.0, minimum=0.0),
    "noise.false_trigger_rate": Field(float, 0.0, minimum=0.0, maximum=1.0),
}
STRUCTURED = ("planes", "gauges", "perturbed")
TOP_ONLY = ("name", "description", "question", "seeds", "solvers", "sweep", "variants", "report")
PLANE_KEYS = ("label", "normal", "offset", "normal_known", "offset_known")
GAUGE_KEYS = ("planes", "first", "second", "distance")
REPORT_KEYS = ("tables", "figures", "figure_solver", "noise_axis")


def supports_device(backend: type[Solver]) -> bool:
    """Whether the back-end has a torch ``device`` option."""
    return backend.supports_device


@dataclass(frozen=True)
class SolverSpec:
    """One back-end under a label, with its options."""

    label: str
    backend: str
    options: dict = field(default_factory=dict)

    def make(self, device: str | None = None) -> Solver:
        """The back-end with its options, on ``device`` where it has that option."""
        cls = REGISTRY[self.backend]
        if device is None or not supports_device(cls):
            return cls(**self.options)
        return cls(**{**self.options, "device": device})

    def not_installed_reason(self) -> str | None:
        cls = REGISTRY[self.backend]
        return None if installed(cls) else f"not installed: needs {', '.join(cls.requires)}"


@dataclass(frozen=True)
class Setting:
    """Everything but the seed and the back-end that defines a trial; plain data, picklable."""

    variant: str
    robot: Robot
    planes: tuple[SimulatedPlane, ...]
    gauges: tuple[Gauge, ...]
    perturbed: tuple[str, ...] | None
    values: dict  # the SCALARS, by name (plane_count resolved)

    def __getitem__(self, name: str):
        return self.values[name]

    def simulation_spec(self, seed: int) -> SimulationSpec:
        v = self.values
        return SimulationSpec(
            robot=self.robot,
            planes=self.planes,
            gauges=self.gauges,
            touches_per_plane=v["touches_per_plane"],
            test_touches_per_plane=v["test_touches_per_plane"],
            test_configurations=v["test_configurations"],
            length_error=v["length_error"],
            angle_error=v["angle_error"],
            encoder_noise=v["noise.encoder"],
            probe_step=v["noise.probe_step"],
            probe_repeatability=v["noise.probe_repeatability"],
            false_trigger_rate=v["noise.false_trigger_rate"],
            perturbed=self.perturbed,
            design=v["design"],
            seed=seed,
        )

    def columns(self) -> dict:
        """The setting columns of a runs.csv row."""
        v = {k: val for k, val in self.values.items() if k in SETTING_COLUMNS}
        return {
            **v,
            "variant": self.variant,
            "robot": self.robot.name,
            "planes": " ".join(p.label for p in self.planes),
            "n_planes": len(self.planes),
            "gauges": " ".join(f"{g.first}-{g.second}:{g.distance:g}" for g in self.gauges),
        }

    @property
    def setting_id(self) -> str:
        content = {
            "variant": self.variant,
            "robot": robot_to_dict(self.robot),
            "planes": [p.__dict__ for p in self.planes],
            "gauges": [g.__dict__ for g in self.gauges],
            "perturbed": self.perturbed,
            "values": self.values,
        }
        return digest(content)


@dataclass(frozen=True)
class Trial:
    """One simulated data set, (setting, seed), and the back-ends that calibrate from it."""

    setting: Setting
    seed: int
    solvers: tuple[SolverSpec, ...]
    device: str | None = (
        None  # torch device for the back-ends with a ``device`` option; not in the row id
    )

    def row_id(self, solver: SolverSpec) -> str:
        """The row's identity: its setting, seed, label, back-end and every option the back-end
        runs with (its defaults included, so a row solved under other defaults is run again)."""
        options = {**REGISTRY[solver.backend].defaults, **solver.options}
        return digest(
            {
                "setting": self.setting.setting_id,
                "seed": self.seed,
                "label": solver.label,
                "backend": solver.backend,
                "options": options,
            }
        )


@dataclass(frozen=True)
class Report:
    tables: tuple[str, ...]
    figures: tuple[str, ...]
    figure_solver: str
    noise_axis: str | None


@dataclass(frozen=True)
class Config:
    path: Path
    name: str
    description: str
    question: str
    settings: tuple[Setting, ...]
    seeds: tuple[int, ...]
    solvers: tuple[SolverSpec, ...]
    swept: tuple[str, ...]
    report: Report

    def trials(self) -> list[Trial]:
        return [Trial(s, seed, self.solvers) for s in self.settings for seed in self.seeds]


def digest(content) -> str:
    text = json.dumps(
        content, sort_keys=True, default=lambda o: list(o) if isinstance(o, tuple) else repr(o)
    )
    return hashlib.sha1(text.encode()).hexdigest()[:16]
