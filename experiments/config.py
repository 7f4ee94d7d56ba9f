"""Experiment configs: one TOML file describes a set of simulated calibration trials; this module
reads and checks it into the :mod:`.schema` objects.

A trial is one (setting, seed): the probing of the planes is simulated once and every back-end
of ``[solvers]`` calibrates from those same touches, each giving one row of ``runs.csv``.
``docs/configs.md`` documents every key, its unit and default, sweeps, variants and ``[report]``;
the shipped configs (``configs/*.toml``) are found by name (:func:`find_config`).  Planes and
gauges take planes.yaml's shapes (a table by label; ``planes = [A, B]``) beside arrays of tables
with ``label`` and ``first``/``second``.

Every error (unknown key, wrong type, unknown solver, option, formulation or robot) is an
:class:`~models.errors.InputError` naming the file and the key.
"""

from __future__ import annotations

import itertools
import tomllib
from pathlib import Path

import numpy as np

from planecal.experiments.schema import (
    DEFAULT_PLANES,
    FIGURES,
    GAUGE_KEYS,
    PLANE_KEYS,
    REPORT_KEYS,
    SCALARS,
    STRUCTURED,
    TABLES,
    TOP_ONLY,
    Config,
    Report,
    Setting,
    SolverSpec,
)
from planecal.models.checks import (
    expect_choice,
    expect_flag,
    expect_keys,
    expect_number,
    expect_text,
    shown,
)
from planecal.models.data import PARALLEL_TOLERANCE, Gauge, normal_and_length
from planecal.models.errors import InputError, PlanecalError
from planecal.models.files import read_text
from planecal.models.kinematics import Robot
from planecal.models.robots import load_robot
from planecal.models.simulate import (
    MAX_ANGLE_ERROR,
    MAX_ENCODER_NOISE,
    SimulatedPlane,
    check_size,
)
from planecal.solvers import DEFAULT_SOLVER
from planecal.solvers.base import REGISTRY

CONFIG_DIR = Path(__file__).parent / "configs"
MAX_SEEDS = 100_000  # trials per setting: more than any run could finish, and a sign of a typo
# The counts the simulator bounds together (its check_size), checked here before any trial runs
SIZE_FIELDS = ("touches_per_plane", "test_touches_per_plane", "test_configurations")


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
        return expect_number(
            value,
            field=key,
            file=self.file,
            integer=spec.kind is int,
            minimum=spec.minimum,
            maximum=spec.maximum,
            exclusive_minimum=spec.exclusive_minimum,
        )

    def boolean(self, value, key: str) -> bool:
        return expect_flag(value, field=key, file=self.file)

    def number(self, value, key: str) -> float:
        return expect_number(value, field=key, file=self.file)

    def string_list(self, value, key: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            self.fail(f"expected a list of strings, got {value!r}", key)
        return tuple(value)

    def planes(self, value, key: str) -> tuple[SimulatedPlane, ...]:
        """Planes as planes.yaml writes them (a table LABEL = {normal, offset, ...}) or as an
        array of tables [[planes]] with a ``label`` each."""
        if isinstance(value, dict) and value and all(isinstance(p, dict) for p in value.values()):
            for label, node in value.items():
                self.keys(node, [k for k in PLANE_KEYS if k != "label"], f"{key}.{label}.")
            nodes = [(f"{key}.{label}", {**node, "label": label}) for label, node in value.items()]
        elif isinstance(value, list) and value and all(isinstance(p, dict) for p in value):
            nodes = [(f"{key}[{i}]", node) for i, node in enumerate(value)]
            for where, node in nodes:
                self.keys(node, PLANE_KEYS, where + ".")
        else:
            self.fail(
                "expected a table of planes (LABEL = {normal = [...], offset = ...}) or a "
                "non-empty array of tables [[planes]]",
                key,
            )
        out = []
        for where, node in nodes:
            for required in ("label", "normal", "offset"):
                if required not in node:
                    self.fail("missing required key", f"{where}.{required}")
            label = node["label"]
            if not isinstance(label, str) or not label:
                self.fail(f"expected a non-empty string, got {label!r}", where + ".label")
            normal, length = normal_and_length(
                node["normal"], file=self.file, line=None, field_name=where + ".normal"
            )
            normal_known = self.boolean(node.get("normal_known", True), where + ".normal_known")
            offset_known = self.boolean(node.get("offset_known", False), where + ".offset_known")
            if offset_known and not normal_known:
                self.fail("a known offset needs a known normal", where + ".offset_known")
            out.append(
                SimulatedPlane(
                    label,
                    tuple(map(float, normal)),
                    self.number(
                        self.number(node["offset"], where + ".offset") / length, where + ".offset"
                    ),
                    normal_known,
                    offset_known,
                )
            )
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
            if "planes" in node:  # planes.yaml's shape: planes = [FIRST, SECOND]
                if "first" in node or "second" in node:
                    self.fail(
                        "name the planes either as planes = [A, B] or as first and second", where
                    )
                pair = node["planes"]
                if not isinstance(pair, list) or len(pair) != 2:
                    self.fail(f"expected two plane labels [A, B], got {pair!r}", where + ".planes")
                node = {**node, "first": pair[0], "second": pair[1]}
            for required in ("first", "second", "distance"):
                if required not in node:
                    self.fail(
                        "missing required key"
                        + (" (or planes = [A, B])" if required != "distance" else ""),
                        f"{where}.{required}",
                    )
            first, second = node["first"], node["second"]
            if not isinstance(first, str) or not isinstance(second, str) or first == second:
                self.fail("the gauge must name two different planes", where)
            out.append(Gauge(first, second, self.number(node["distance"], where + ".distance")))
        return tuple(out)


def shipped_configs() -> dict[str, Path]:
    """The configs that come with planecal, by name (their file stem)."""
    return {p.stem: p for p in sorted(CONFIG_DIR.glob("*.toml"))}


def find_config(source) -> Path:
    """A config file's path, or the shipped config of that name (as robots are found by name)."""
    path = Path(source)
    shipped = shipped_configs()
    if not path.exists() and str(source) in shipped:
        return shipped[str(source)]
    if not path.exists():
        raise InputError(
            f"no such config file or shipped config (shipped: {', '.join(shipped)})",
            file=str(source),
        )
    return path


def load_config(source) -> Config:
    """Read and validate an experiment config, a path or a shipped config's name (see the module
    docstring and docs/configs.md)."""
    path = find_config(source)
    file = str(path)
    text = read_text(path)
    try:
        raw = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer past Python's int-to-text limit
        raise InputError(f"not valid TOML ({exc})", file=file) from None
    except RecursionError:
        raise InputError("not valid TOML (nested too deeply)", file=file) from None
    check = _Checker(file)
    check.keys(
        raw, set(SCALARS) - {k for k in SCALARS if "." in k} | {"noise", *STRUCTURED, *TOP_ONLY}, ""
    )
    base = _overrides(check, raw, "")
    sweep = _sweep(check, raw.get("sweep", {}))
    variants = _variants(check, raw.get("variants", {}), sweep)
    seeds = _seeds(check, raw.get("seeds", 1))
    solvers = _solvers(check, raw.get("solvers"))
    name = raw.get("name", path.stem)
    description = raw.get("description", "")
    question = raw.get("question", "")
    expect_text(name, field="name", file=file)
    for key, value in (("description", description), ("question", question)):
        if not isinstance(value, str):
            check.fail(f"expected a string, got {value!r}", key)
    robots: dict[str, Robot] = {}
    settings = []
    swept = dict.fromkeys(sweep)
    for variant, (overrides, own) in variants.items():
        axes = {**sweep, **own}
        swept.update(dict.fromkeys(own))
        for combo in itertools.product(*axes.values()):
            values = {**base, **overrides, **dict(zip(axes, combo, strict=True))}
            settings.append(_resolve(check, path, variant, values, robots))
    report = _report(check, raw.get("report", {}), solvers, tuple(swept))
    return Config(
        path, name, description, question, tuple(settings), seeds, solvers, tuple(swept), report
    )


def _overrides(check: _Checker, table: dict, prefix: str) -> dict:
    """The scalar and structured fields a table sets, checked, by field name."""
    out = {}
    for key, value in table.items():
        if key in SCALARS:
            out[key] = check.scalar(key, value, prefix + key)
        elif key == "noise":
            check.keys(
                value,
                [k.split(".", 1)[1] for k in SCALARS if k.startswith("noise.")],
                prefix + "noise.",
            )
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
            reason = (
                " (sweep planes and gauges with [variants.NAME])"
                if name.split(".")[0] in STRUCTURED
                else ""
            )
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
        check.keys(
            overrides,
            set(SCALARS) - {k for k in SCALARS if "." in k} | {"noise", "sweep", *STRUCTURED},
            prefix,
        )
        own = _sweep(check, overrides.get("sweep", {}), prefix + "sweep")
        out[name] = (_overrides(check, overrides, prefix), own)
        for key in [*out[name][0], *own]:
            if key in sweep:
                check.fail("is swept under [sweep] too; set it in one place", prefix + key)
            if key in own and key in out[name][0]:
                check.fail(
                    "is both set and swept in this variant; set it in one place", prefix + key
                )
    return out


def _seeds(check: _Checker, value) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= MAX_SEEDS:
            check.fail(
                f"the number of seeds must be between 1 and {MAX_SEEDS}, got {shown(value)}",
                "seeds",
            )
        return tuple(range(value))
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)
    ):
        check.fail(
            f"expected a count or a non-empty list of non-negative integers, got {shown(value)}",
            "seeds",
        )
    if len(value) > MAX_SEEDS:
        check.fail(f"lists more than {MAX_SEEDS} seeds", "seeds")
    if len(set(value)) != len(value):
        check.fail("lists a seed twice", "seeds")
    return tuple(value)


def _solvers(check: _Checker, table) -> tuple[SolverSpec, ...]:
    if table is None:
        check.fail("missing: add at least one [solvers.NAME] table", "solvers")
    if (
        not isinstance(table, dict)
        or not table
        or not all(isinstance(v, dict) for v in table.values())
    ):
        check.fail("expected one or more tables [solvers.NAME] of options", "solvers")
    out = []
    for label, options in table.items():
        key = f"solvers.{label}"
        options = dict(options)
        backend = options.pop("backend", label)
        if backend not in REGISTRY:
            check.fail(
                f"unknown solver {backend!r} (registered: {', '.join(REGISTRY) or 'none'})",
                key + (".backend" if backend != label else ""),
            )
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
            check.fail(
                f"asks for {count} planes but only {len(planes)} are defined", where + "plane_count"
            )
        planes = planes[:count]
    scalars["plane_count"] = len(planes)
    check_size(
        scalars["touches_per_plane"],
        scalars["test_touches_per_plane"],
        len(planes),
        scalars["test_configurations"],
        fields=tuple(where + k for k in SIZE_FIELDS),
        file=check.file,
    )
    for key, bound in (("angle_error", MAX_ANGLE_ERROR), ("noise.encoder", MAX_ENCODER_NOISE)):
        expect_number(scalars[key], field=where + key, file=check.file, maximum=bound)
    gauges = values.get("gauges", ())
    by_label = {p.label: p for p in planes}
    for i, g in enumerate(gauges):
        key = f"{where}gauges[{i}]"
        for label in (g.first, g.second):
            if label not in by_label:
                check.fail(
                    f"plane {label!r} is not among the planes used ({', '.join(by_label)})", key
                )
        a, b = by_label[g.first], by_label[g.second]
        cos = float(np.dot(a.normal, b.normal))
        if abs(abs(cos) - 1) > PARALLEL_TOLERANCE:
            check.fail(f"planes {g.first!r} and {g.second!r} are not parallel", key)
        if abs(np.sign(cos) * b.offset - a.offset - g.distance) > 1e-9 * max(1.0, abs(g.distance)):
            check.fail(
                f"distance {g.distance:g} does not match the planes' offsets "
                f"({a.offset:g} and {b.offset:g})",
                key + ".distance",
            )
    perturbed = values.get("perturbed")
    if perturbed is not None:
        unknown = sorted(set(perturbed) - set(robot.parameter_names))
        if unknown:
            check.fail(
                f"unknown parameter(s) {', '.join(unknown)} (the robot has "
                f"{', '.join(robot.parameter_names)})",
                where + "perturbed",
            )
    return Setting(variant, robot, tuple(planes), tuple(gauges), perturbed, scalars)


def _report(check: _Checker, table, solvers, sweep) -> Report:
    check.keys(table, REPORT_KEYS, "report.")
    chosen = {}
    for key, allowed, default in (
        ("tables", TABLES, ("accuracy", "runtime")),
        ("figures", FIGURES, ()),
    ):
        values = check.string_list(table.get(key, list(default)), f"report.{key}")
        for v in values:
            if v not in allowed:
                check.fail(
                    f"unknown {key[:-1]} {v!r} (choose from {', '.join(allowed)})", f"report.{key}"
                )
        chosen[key] = values
    labels = [s.label for s in solvers]
    default = next((s.label for s in solvers if s.label == DEFAULT_SOLVER), labels[0])
    figure_solver = table.get("figure_solver", default)
    if figure_solver not in labels:
        check.fail(
            f"{figure_solver!r} is not one of the solvers ({', '.join(labels)})",
            "report.figure_solver",
        )
    noise_axis = table.get("noise_axis", next((k for k in sweep if k.startswith("noise.")), None))
    if noise_axis is not None and noise_axis not in sweep:
        check.fail(
            f"{noise_axis!r} is not swept (swept: {', '.join(sweep) or 'nothing'})",
            "report.noise_axis",
        )
    if noise_axis is None and (
        "noise" in chosen["tables"] or "accuracy_vs_noise" in chosen["figures"]
    ):
        check.fail(
            "the noise table and plot need a swept noise field ([sweep] noise.encoder = [...])",
            "report.noise_axis",
        )
    return Report(tuple(chosen["tables"]), tuple(chosen["figures"]), figure_solver, noise_axis)
