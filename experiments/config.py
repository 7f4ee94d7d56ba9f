"""Experiment configs: one TOML file describes a set of simulated calibration trials; this module
reads and checks it into the :mod:`.schema` objects.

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

import itertools
import tomllib
from pathlib import Path

import numpy as np

from planecal.models.checks import expect_choice, expect_flag, expect_keys, expect_number
from planecal.models.data import PARALLEL_TOLERANCE, Gauge
from planecal.models.errors import InputError, PlanecalError
from planecal.models.kinematics import Robot
from planecal.models.robots import load_robot
from planecal.models.simulate import SimulatedPlane
from planecal.solvers.base import REGISTRY

from .schema import (DEFAULT_PLANES, FIGURES, GAUGE_KEYS, PLANE_KEYS, REPORT_KEYS, SCALARS, STRUCTURED, TABLES,
                     TOP_ONLY, Config, Report, Setting, SolverSpec)


class _Checker:
    """Type and value checks that name the file and the key."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, message: str, key: str):
        raise InputError(message, file=self.file, field=key)

    def keys(self, table, allowed, prefix: str):
        expect_keys(table, allowed, prefix=prefix, file=self.file)

    def scalar(self, name: str, value, key: str):
        spec = SCALARS[name]
        if spec.choices:
            return expect_choice(value, spec.choices, field=key, file=self.file)
        if spec.kind is str:
            if not isinstance(value, str):
                self.fail(f"expected a string, got {value!r}", key)
            return value
        return expect_number(value, field=key, file=self.file, integer=spec.kind is int, minimum=spec.minimum,
                             maximum=spec.maximum, exclusive_minimum=spec.exclusive_minimum)

    def boolean(self, value, key: str) -> bool:
        return expect_flag(value, field=key, file=self.file)

    def number(self, value, key: str) -> float:
        return expect_number(value, field=key, file=self.file)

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
