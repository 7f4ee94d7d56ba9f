"""Experiment configs: one TOML file describes a set of simulated calibration trials.

A trial is one (setting, seed): the probing of the planes is simulated once and every back-end
of ``[solvers]`` calibrates from those same touches, each giving one row of ``runs.csv``.

Top-level keys (default in brackets; ``length`` is the robot's length unit, mm for the PUMA)::

    name = "paper_simulation"      # title of the experiment [the file's stem]
    description = "..."            # one line for the reports [""]
    robot = "puma560-paper"        # built-in name or robot.yaml path (relative to this file)
    touches_per_plane = 40         # calibration touches per plane [40]
    test_touches_per_plane = 0     # held-out touches per plane (Table 3, held-out deviation) [0]
    test_configurations = 200      # random held-out configurations for the position error [200]
    length_error = 2.0             # induced errors uniform in +-length_error (length) [2.0]
    angle_error = 0.02             # ... and +-angle_error (rad) [0.02]
    perturbed = ["a2", "d4"]       # parameters to perturb [all of them, as in the paper]
    formulation = "aligned-difference"   # aligned-difference | normal-consistency | point-to-plane
                                         # [point-to-plane]
    free = "identifiable"          # identifiable (a minimal identifiable set) | all [identifiable]
    ridge = 0.0                    # Lambda on every free robot parameter (scaled units) [0]
    plane_count = 3                # use only the first N of ``planes`` [all]
    seeds = 5                      # N (seeds 0..N-1) or a list of seeds [1]

    [noise]
    encoder = 0.0                  # std of each joint reading (rad) [0]
    probe_step = 1.0               # probing step (length); the retract step is a tenth [1.0]
    probe_repeatability = 0.0      # std of the trigger point along the approach (length) [0]
    false_trigger_rate = 0.0       # fraction of touches recorded 1-5 length units early [0]

    [[planes]]                     # [the paper's X (x = 500), Y (y = 500), Z (z = 0)]
    label = "X"
    normal = [1, 0, 0]             # the true plane is normal . p = offset
    offset = 500.0
    normal_known = true            # is the user told the normal? [true]
    offset_known = false           # ... and the offset (needs a known normal)? [false]

    [[gauges]]                     # a known distance between two parallel planes [none]
    first = "Z"
    second = "Z2"
    distance = 200.0               # offset(second) - offset(first) along first's normal

    [solvers.lm]                   # one table per back-end: its options (see solvers/); a
    [solvers.lm_minpack]           # registered back-end that is not installed gives "skipped"
    backend = "lm"                 # rows.  A second option set of one back-end runs under its
    method = "minpack"             # own label, naming the back-end in ``backend``.

Sweeps.  Keys whose values are lists by nature (``planes``, ``normal``, ``seeds``) are never
swept implicitly; instead:

* ``[sweep]`` maps a scalar field to the list of values to try; the runner takes the cross
  product.  Sweepable fields: the scalar keys above and ``noise.<key>`` (write
  ``noise.encoder = [0, 1e-5]`` or ``"noise.encoder" = [...]``).
* ``[variants.NAME]`` are named sets of overrides of any key above except ``seeds``, ``solvers``
  and ``name`` (e.g. other planes and a gauge, another formulation), run side by side and
  crossed with the sweep.  A variant may have its own ``[variants.NAME.sweep]``, crossed with
  the global one: one variant per question of a design study.  A field is set or swept in one
  place only.

``[report]`` chooses what is written after the run::

    tables = ["accuracy", "runtime"]      # accuracy | noise | runtime | parameters | table3
    figures = ["fig3"]                    # fig3 | fig4 | accuracy_vs_noise | runtime_vs_touches
    figure_solver = "lm"                  # whose result fig3/fig4/parameters show [first solver]
    noise_axis = "noise.encoder"          # x axis of the noise table and plot [first swept noise.*]

Every error (unknown key, wrong type, unknown solver, option, formulation or robot) is an
:class:`~models.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planecal.models.data import MIN_TOUCHES_PER_PLANE, PARALLEL_TOLERANCE, Gauge
from planecal.models.errors import InputError, PlanecalError
from planecal.models.kinematics import Robot
from planecal.models.problem import FORMULATIONS
from planecal.models.robots import load_robot, robot_to_dict
from planecal.models.simulate import SimulatedPlane, SimulationSpec
from planecal.solvers.base import REGISTRY, Solver, installed

FREE_CHOICES = ("identifiable", "all")
TABLES = ("accuracy", "noise", "runtime", "parameters", "table3")
FIGURES = ("fig3", "fig4", "accuracy_vs_noise", "runtime_vs_touches")
DEFAULT_PLANES = (
    {"label": "X", "normal": [1.0, 0.0, 0.0], "offset": 500.0},
    {"label": "Y", "normal": [0.0, 1.0, 0.0], "offset": 500.0},
    {"label": "Z", "normal": [0.0, 0.0, 1.0], "offset": 0.0},
)


@dataclass(frozen=True)
class Field:
    kind: type  # int, float or str
    default: Any
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None
    strictly_positive: bool = False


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
    "noise.encoder": Field(float, 0.0, minimum=0.0),
    "noise.probe_step": Field(float, 1.0, minimum=0.0, strictly_positive=True),
    "noise.probe_repeatability": Field(float, 0.0, minimum=0.0),
    "noise.false_trigger_rate": Field(float, 0.0, minimum=0.0, maximum=1.0),
}
STRUCTURED = ("planes", "gauges", "perturbed")
TOP_ONLY = ("name", "description", "seeds", "solvers", "sweep", "variants", "report")
PLANE_KEYS = ("label", "normal", "offset", "normal_known", "offset_known")
GAUGE_KEYS = ("first", "second", "distance")
REPORT_KEYS = ("tables", "figures", "figure_solver", "noise_axis")
SETTING_COLUMNS = ("variant", "robot", "planes", "gauges", "n_planes", "touches_per_plane",
                   "test_touches_per_plane", "test_configurations", "length_error", "angle_error",
                   "formulation", "free", "ridge", "noise.encoder", "noise.probe_step",
                   "noise.probe_repeatability", "noise.false_trigger_rate")


@dataclass(frozen=True)
class SolverSpec:
    """One back-end under a label, with its options."""

    label: str
    backend: str
    options: dict = field(default_factory=dict)

    def make(self, device: str | None = None) -> Solver:
        """The back-end with its options, on ``device`` where it has that option."""
        cls = REGISTRY[self.backend]
        if device is None or "device" not in cls.defaults:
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
            robot=self.robot, planes=self.planes, gauges=self.gauges,
            touches_per_plane=v["touches_per_plane"], test_touches_per_plane=v["test_touches_per_plane"],
            test_configurations=v["test_configurations"], length_error=v["length_error"],
            angle_error=v["angle_error"], encoder_noise=v["noise.encoder"], probe_step=v["noise.probe_step"],
            probe_repeatability=v["noise.probe_repeatability"],
            false_trigger_rate=v["noise.false_trigger_rate"], perturbed=self.perturbed, seed=seed)

    def columns(self) -> dict:
        """The setting columns of a runs.csv row."""
        v = {k: val for k, val in self.values.items() if k in SETTING_COLUMNS}
        return {**v, "variant": self.variant, "robot": self.robot.name,
                "planes": " ".join(p.label for p in self.planes), "n_planes": len(self.planes),
                "gauges": " ".join(f"{g.first}-{g.second}:{g.distance:g}" for g in self.gauges)}

    @property
    def setting_id(self) -> str:
        content = {"variant": self.variant, "robot": robot_to_dict(self.robot),
                   "planes": [p.__dict__ for p in self.planes], "gauges": [g.__dict__ for g in self.gauges],
                   "perturbed": self.perturbed, "values": self.values}
        return digest(content)


@dataclass(frozen=True)
class Trial:
    """One simulated data set, (setting, seed), and the back-ends that calibrate from it."""

    setting: Setting
    seed: int
    solvers: tuple[SolverSpec, ...]
    device: str | None = None  # torch device for the back-ends with a ``device`` option; not in the row id

    def row_id(self, solver: SolverSpec) -> str:
        return digest({"setting": self.setting.setting_id, "seed": self.seed, "label": solver.label,
                       "backend": solver.backend, "options": solver.options})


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
    settings: tuple[Setting, ...]
    seeds: tuple[int, ...]
    solvers: tuple[SolverSpec, ...]
    swept: tuple[str, ...]
    report: Report

    def trials(self) -> list[Trial]:
        return [Trial(s, seed, self.solvers) for s in self.settings for seed in self.seeds]


def digest(content) -> str:
    text = json.dumps(content, sort_keys=True, default=lambda o: list(o) if isinstance(o, tuple) else repr(o))
    return hashlib.sha1(text.encode()).hexdigest()[:16]


class _Checker:
    """Type and value checks that name the file and the key."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, message: str, key: str):
        raise InputError(message, file=self.file, field=key)

    def keys(self, table, allowed, prefix: str):
        if not isinstance(table, dict):
            self.fail("expected a table", prefix.rstrip("."))
        for key in table:
            if key not in allowed:
                self.fail(f"unknown key (allowed: {', '.join(sorted(allowed))})", prefix + key)

    def scalar(self, name: str, value, key: str):
        spec = SCALARS[name]
        if spec.kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            self.fail(f"expected an integer, got {value!r}", key)
        if spec.kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                self.fail(f"expected a number, got {value!r}", key)
            value = float(value)
        if spec.kind is str and not isinstance(value, str):
            self.fail(f"expected a string, got {value!r}", key)
        if spec.choices and value not in spec.choices:
            self.fail(f"must be one of {', '.join(spec.choices)}, got {value!r}", key)
        if spec.minimum is not None and (value < spec.minimum or (spec.strictly_positive and value <= 0)):
            self.fail(f"must be {'>' if spec.strictly_positive else '>='} {spec.minimum:g}, got {value!r}", key)
        if spec.maximum is not None and value > spec.maximum:
            self.fail(f"must be <= {spec.maximum:g}, got {value!r}", key)
        return value

    def boolean(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(f"expected true or false, got {value!r}", key)
        return value

    def number(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            self.fail(f"expected a number, got {value!r}", key)
        return float(value)

    def string_list(self, value, key: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            self.fail(f"expected a list of strings, got {value!r}", key)
        return tuple(value)

    def planes(self, value, key: str) -> tuple[SimulatedPlane, ...]:
        if not isinstance(value, list) or not value or not all(isinstance(p, dict) for p in value):
            self.fail("expected a non-empty array of tables [[planes]]", key)
        out = []
        for i, node in enumerate(value):
            where = f"{key}[{i}]"
            self.keys(node, PLANE_KEYS, where + ".")
            for required in ("label", "normal", "offset"):
                if required not in node:
                    self.fail("missing required key", f"{where}.{required}")
            label = node["label"]
            if not isinstance(label, str) or not label:
                self.fail(f"expected a non-empty string, got {label!r}", where + ".label")
            normal = node["normal"]
            if (not isinstance(normal, list) or len(normal) != 3
                    or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in normal)
                    or not np.all(np.isfinite(normal)) or not np.any(normal)):
                self.fail(f"expected three numbers, not all zero, got {normal!r}", where + ".normal")
            normal_known = self.boolean(node.get("normal_known", True), where + ".normal_known")
            offset_known = self.boolean(node.get("offset_known", False), where + ".offset_known")
            if offset_known and not normal_known:
                self.fail("a known offset needs a known normal", where + ".offset_known")
            scale = float(np.linalg.norm(normal))
            out.append(SimulatedPlane(label, tuple(float(c) / scale for c in normal),
                                      self.number(node["offset"], where + ".offset") / scale,
                                      normal_known, offset_known))
        labels = [p.label for p in out]
        for label in labels:
            if labels.count(label) > 1:
                self.fail(f"plane label {label!r} is used twice", key)
        return tuple(out)

    def gauges(self, value, key: str) -> tuple[Gauge, ...]:
        if not isinstance(value, list) or not all(isinstance(g, dict) for g in value):
            self.fail("expected an array of tables [[gauges]]", key)
        out = []
        for i, node in enumerate(value):
            where = f"{key}[{i}]"
            self.keys(node, GAUGE_KEYS, where + ".")
            for required in GAUGE_KEYS:
                if required not in node:
                    self.fail("missing required key", f"{where}.{required}")
            first, second = node["first"], node["second"]
            if not isinstance(first, str) or not isinstance(second, str) or first == second:
                self.fail("first and second must name two different planes", where)
            out.append(Gauge(first, second, self.number(node["distance"], where + ".distance")))
        return tuple(out)


def load_config(path) -> Config:
    """Read and validate an experiment config (see the module docstring)."""
    path = Path(path)
    file = str(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"cannot read config ({exc.strerror})", file=file) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc})", file=file) from None
    check = _Checker(file)
    check.keys(raw, set(SCALARS) - {k for k in SCALARS if "." in k} | {"noise", *STRUCTURED, *TOP_ONLY}, "")
    base = _overrides(check, raw, "")
    sweep = _sweep(check, raw.get("sweep", {}))
    variants = _variants(check, raw.get("variants", {}), sweep)
    seeds = _seeds(check, raw.get("seeds", 1))
    solvers = _solvers(check, raw.get("solvers"))
    name = raw.get("name", path.stem)
    description = raw.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            check.fail(f"expected a string, got {value!r}", key)
    robots: dict[str, Robot] = {}
    settings = []
    swept = dict.fromkeys(sweep)
    for variant, (overrides, own) in variants.items():
        axes = {**sweep, **own}
        swept.update(dict.fromkeys(own))
        for combo in itertools.product(*axes.values()):
            values = {**base, **overrides, **dict(zip(axes, combo))}
            settings.append(_resolve(check, path, variant, values, robots))
    report = _report(check, raw.get("report", {}), solvers, tuple(swept))
    return Config(path, name, description, tuple(settings), seeds, solvers, tuple(swept), report)


def _overrides(check: _Checker, table: dict, prefix: str) -> dict:
    """The scalar and structured fields a table sets, checked, by field name."""
    out = {}
    for key, value in table.items():
        if key in SCALARS:
            out[key] = check.scalar(key, value, prefix + key)
        elif key == "noise":
            check.keys(value, [k.split(".", 1)[1] for k in SCALARS if k.startswith("noise.")], prefix + "noise.")
            for sub, v in value.items():
                out[f"noise.{sub}"] = check.scalar(f"noise.{sub}", v, f"{prefix}noise.{sub}")
        elif key == "planes":
            out[key] = check.planes(value, prefix + key)
        elif key == "gauges":
            out[key] = check.gauges(value, prefix + key)
        elif key == "perturbed":
            out[key] = check.string_list(value, prefix + key)
    return out


def _flatten(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def _sweep(check: _Checker, table, where: str = "sweep") -> dict[str, list]:
    if not isinstance(table, dict):
        check.fail("expected a table of field = [values]", where)
    out = {}
    for name, values in _flatten(table).items():
        key = f"{where}.{name}"
        if name not in SCALARS:
            reason = " (sweep planes and gauges with [variants.NAME])" if name.split(".")[0] in STRUCTURED else ""
            check.fail(f"cannot sweep this field{reason}; sweepable: {', '.join(SCALARS)}", key)
        if not isinstance(values, list) or not values:
            check.fail(f"expected a non-empty list of values, got {values!r}", key)
        out[name] = [check.scalar(name, v, f"{key}[{i}]") for i, v in enumerate(values)]
        if len(set(map(repr, out[name]))) != len(out[name]):
            check.fail("lists a value twice", key)
    return out


def _variants(check: _Checker, table, sweep) -> dict[str, tuple[dict, dict]]:
    """Each variant's (overrides, own sweep); no field is set in two places."""
    if not isinstance(table, dict) or not all(isinstance(v, dict) for v in table.values()):
        check.fail("expected tables [variants.NAME]", "variants")
    if not table:
        return {"default": ({}, {})}
    out = {}
    for name, overrides in table.items():
        prefix = f"variants.{name}."
        check.keys(overrides, set(SCALARS) - {k for k in SCALARS if "." in k} | {"noise", "sweep", *STRUCTURED},
                   prefix)
        own = _sweep(check, overrides.get("sweep", {}), prefix + "sweep")
        out[name] = (_overrides(check, overrides, prefix), own)
        for key in [*out[name][0], *own]:
            if key in sweep:
                check.fail("is swept under [sweep] too; set it in one place", prefix + key)
            if key in own and key in out[name][0]:
                check.fail("is both set and swept in this variant; set it in one place", prefix + key)
    return out


def _seeds(check: _Checker, value) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            check.fail(f"the number of seeds must be >= 1, got {value}", "seeds")
        return tuple(range(value))
    if (not isinstance(value, list) or not value
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)):
        check.fail(f"expected a count or a non-empty list of non-negative integers, got {value!r}", "seeds")
    if len(set(value)) != len(value):
        check.fail("lists a seed twice", "seeds")
    return tuple(value)


def _solvers(check: _Checker, table) -> tuple[SolverSpec, ...]:
    if table is None:
        check.fail("missing: add at least one [solvers.NAME] table", "solvers")
    if not isinstance(table, dict) or not table or not all(isinstance(v, dict) for v in table.values()):
        check.fail("expected one or more tables [solvers.NAME] of options", "solvers")
    out = []
    for label, options in table.items():
        key = f"solvers.{label}"
        options = dict(options)
        backend = options.pop("backend", label)
        if backend not in REGISTRY:
            check.fail(f"unknown solver {backend!r} (registered: {', '.join(REGISTRY) or 'none'})",
                       key + (".backend" if backend != label else ""))
        try:
            REGISTRY[backend](**options)
        except PlanecalError as exc:
            check.fail(str(exc), key)
        out.append(SolverSpec(label, backend, options))
    return tuple(out)


def _resolve(check: _Checker, path: Path, variant: str, values: dict, robots: dict) -> Setting:
    where = "" if variant == "default" else f"variants.{variant}."
    scalars = {name: values.get(name, spec.default) for name, spec in SCALARS.items()}
    name = scalars["robot"]
    if name not in robots:
        local = path.parent / name
        try:
            robots[name] = load_robot(local if local.is_file() else name)
        except InputError as exc:
            check.fail(f"cannot load robot {name!r}: {exc}", "robot")
    robot = robots[name]
    planes = values.get("planes") or check.planes([dict(p) for p in DEFAULT_PLANES], "planes")
    count = scalars["plane_count"]
    if count is not None:
        if count > len(planes):
            check.fail(f"asks for {count} planes but only {len(planes)} are defined", where + "plane_count")
        planes = planes[:count]
    scalars["plane_count"] = len(planes)
    gauges = values.get("gauges", ())
    by_label = {p.label: p for p in planes}
    for i, g in enumerate(gauges):
        key = f"{where}gauges[{i}]"
        for label in (g.first, g.second):
            if label not in by_label:
                check.fail(f"plane {label!r} is not among the planes used ({', '.join(by_label)})", key)
        a, b = by_label[g.first], by_label[g.second]
        cos = float(np.dot(a.normal, b.normal))
        if abs(abs(cos) - 1) > PARALLEL_TOLERANCE:
            check.fail(f"planes {g.first!r} and {g.second!r} are not parallel", key)
        if abs(np.sign(cos) * b.offset - a.offset - g.distance) > 1e-9 * max(1.0, abs(g.distance)):
            check.fail(f"distance {g.distance:g} does not match the planes' offsets "
                       f"({a.offset:g} and {b.offset:g})", key + ".distance")
    perturbed = values.get("perturbed")
    if perturbed is not None:
        unknown = sorted(set(perturbed) - set(robot.parameter_names))
        if unknown:
            check.fail(f"unknown parameter(s) {', '.join(unknown)} (the robot has "
                       f"{', '.join(robot.parameter_names)})", where + "perturbed")
    return Setting(variant, robot, tuple(planes), tuple(gauges), perturbed, scalars)


def _report(check: _Checker, table, solvers, sweep) -> Report:
    check.keys(table, REPORT_KEYS, "report.")
    chosen = {}
    for key, allowed, default in (("tables", TABLES, ("accuracy", "runtime")), ("figures", FIGURES, ())):
        values = check.string_list(table.get(key, list(default)), f"report.{key}")
        for v in values:
            if v not in allowed:
                check.fail(f"unknown {key[:-1]} {v!r} (choose from {', '.join(allowed)})", f"report.{key}")
        chosen[key] = values
    labels = [s.label for s in solvers]
    figure_solver = table.get("figure_solver", labels[0])
    if figure_solver not in labels:
        check.fail(f"{figure_solver!r} is not one of the solvers ({', '.join(labels)})", "report.figure_solver")
    noise_axis = table.get("noise_axis", next((k for k in sweep if k.startswith("noise.")), None))
    if noise_axis is not None and noise_axis not in sweep:
        check.fail(f"{noise_axis!r} is not swept (swept: {', '.join(sweep) or 'nothing'})", "report.noise_axis")
    if noise_axis is None and ("noise" in chosen["tables"] or "accuracy_vs_noise" in chosen["figures"]):
        check.fail("the noise table and plot need a swept noise field ([sweep] noise.encoder = [...])",
                   "report.noise_axis")
    return Report(tuple(chosen["tables"]), tuple(chosen["figures"]), figure_solver, noise_axis)
