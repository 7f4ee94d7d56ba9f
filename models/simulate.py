"""Simulator of the paper's data collection (Sect. 4-5).

An "actual" robot (nominal plus induced errors) touches each plane from random configurations
within its joint limits: the controller moves the probe toward the plane along its normal (a
resolved-rate line in joint space, planned on the nominal model) in steps until the trigger
fires, then retracts in steps of one tenth until it releases, and records the joint readings.
The recorded touch therefore lies up to one retract step off the plane (the paper's ~0.1 mm),
plus probe repeatability, encoder noise and optional false triggers.  Everything is seeded.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from .approach import Request, approach, approach_direction, approach_many, draw_starts
from .checks import expect_number
from .compliance import check_masses, compliant_joints
from .data import Gauge, PlaneSet, PlaneSpec, TouchSet, save_joints, save_planes, save_touches
from .design import plan_touches
from .errors import InputError
from .files import staged_directory, write_atomically
from .kinematics import Robot
from .noise import NoiseModel
from .robots import load_robot, robot_to_dict, save_robot

PLANNED_BACKOFF = 50.0  # length units above a planned touch where its approach starts: beyond the
# nominal model's error, so the actual tip starts above the plane
RETRACT_FRACTION = (
    0.1  # the probe retracts in steps of this fraction of its approach step (Sect. 4)
)
# Bounds on a simulation's size, checked before anything is drawn: a plane's touches are found
# from 8 random starts each, approached together, and the touches of every plane are held and
# written together.
MAX_TOUCHES_PER_PLANE = 100_000  # calibration and held-out touches of one plane
MAX_TOUCHES = 1_000_000  # over all planes
MAX_TEST_CONFIGURATIONS = 100_000
MAX_ANGLE_ERROR = np.pi  # rad: an angle perturbed within +-pi takes every value already
MAX_ENCODER_NOISE = 0.1  # rad (5.7 deg): readings this noisy say nothing of the geometry
FILES = (
    "robot.yaml",
    "planes.yaml",
    "touches.csv",
    "test_touches.csv",
    "test_joints.csv",
    "truth.yaml",
)  # what :meth:`SimulatedDataset.write` writes


def check_size(
    touches_per_plane: int,
    test_touches_per_plane: int,
    planes: int,
    test_configurations: int = 0,
    *,
    fields=("touches_per_plane", "test_touches_per_plane", "test_configurations"),
    file=None,
) -> None:
    """Refuse a simulation larger than :data:`MAX_TOUCHES_PER_PLANE` touches on a plane,
    :data:`MAX_TOUCHES` in all or :data:`MAX_TEST_CONFIGURATIONS` held-out configurations, before
    anything is allocated; ``fields`` name the three counts in the error (the larger of the
    first two is the field at fault), ``file`` the file they come from."""
    touches, test, configurations = fields
    per_plane = touches_per_plane + test_touches_per_plane
    field, other = (
        (touches, test) if touches_per_plane >= test_touches_per_plane else (test, touches)
    )
    if per_plane > MAX_TOUCHES_PER_PLANE:
        raise InputError(
            f"{touches_per_plane} touches and {test_touches_per_plane} held-out touches per plane "
            f"(with `{other}`) exceed the {MAX_TOUCHES_PER_PLANE} a plane's simulation takes",
            file=file,
            field=field,
        )
    if per_plane * planes > MAX_TOUCHES:
        raise InputError(
            f"{per_plane} touches (with `{other}`) on each of {planes} planes exceed the "
            f"{MAX_TOUCHES} a simulation takes in all",
            file=file,
            field=field,
        )
    if test_configurations > MAX_TEST_CONFIGURATIONS:
        raise InputError(
            f"must be at most {MAX_TEST_CONFIGURATIONS}, got {test_configurations}",
            file=file,
            field=configurations,
        )


@dataclass(frozen=True)
class SimulatedPlane:
    """A true plane ``normal . x = offset`` and what the user is told about it."""

    label: str
    normal: tuple[float, float, float]
    offset: float
    normal_known: bool = True
    offset_known: bool = False


@dataclass(frozen=True)
class SimulationSpec:
    robot: str = "puma560-paper"
    planes: tuple[SimulatedPlane, ...] = (
        SimulatedPlane("X", (1.0, 0.0, 0.0), 500.0),
        SimulatedPlane("Y", (0.0, 1.0, 0.0), 500.0),
        SimulatedPlane("Z", (0.0, 0.0, 1.0), 0.0),
    )
    gauges: tuple[Gauge, ...] = ()
    touches_per_plane: int = 40
    test_touches_per_plane: int = 0
    test_configurations: int = 200
    length_error: float = 2.0
    angle_error: float = 0.02
    encoder_noise: float = 0.0
    probe_step: float = 1.0
    probe_repeatability: float = 0.0
    false_trigger_rate: float = 0.0
    false_trigger_height: tuple[float, float] = (1.0, 5.0)
    approach_range: tuple[float, float] = (5.0, 150.0)
    perturbed: tuple[str, ...] | None = None
    design: str = "random"  # or a criterion of models.design: the calibration touches are planned
    design_candidates: int = 1000
    # (joint from 1, rad per N m): the actual robot's joint compliance under gravity (the
    # nominal robot's masses; the nominal model has none)
    compliance: tuple[tuple[int, float], ...] = ()
    seed: int = 0

    def noise_model(self) -> NoiseModel:
        """The noise model of this simulation (false triggers aside): the probe retracts in steps
        of one tenth of ``probe_step``."""
        return NoiseModel(
            self.encoder_noise, self.probe_step * RETRACT_FRACTION, self.probe_repeatability
        )


@dataclass
class SimulatedDataset:
    spec: SimulationSpec
    nominal: Robot
    actual: Robot
    planes: PlaneSet
    true_planes: dict[str, tuple[np.ndarray, float]]
    touches: TouchSet
    test_touches: TouchSet
    test_q: np.ndarray
    false_trigger: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    align_q: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 0))
    )  # for the metrics' alignment

    def __repr__(self) -> str:
        """What was simulated, in counts: the robot, the touches and the held-out data."""
        return (
            f"SimulatedDataset({self.nominal.name!r} with induced errors, seed {self.spec.seed}: "
            f"{self.touches!r}, {len(self.test_touches)} held-out touches, "
            f"{len(self.test_q)} held-out configurations, "
            f"{int(np.count_nonzero(self.false_trigger))} false triggers)"
        )

    @property
    def induced_errors(self) -> dict[str, float]:
        """Actual minus nominal per parameter of the actual robot (a compliance the nominal model
        lacks counts from 0)."""
        nominal = dict(zip(self.nominal.parameter_names, self.nominal.parameters, strict=True))
        return {
            name: float(value) - nominal.get(name, 0.0)
            for name, value in zip(self.actual.parameter_names, self.actual.parameters, strict=True)
        }

    def write(self, directory) -> dict[str, Path]:
        """Write the files a user brings (robot, planes, touches; angles in the robot file's unit)
        plus held-out touches and configurations and the truth (:data:`FILES`), into
        ``directory``: all of them or, where a write fails, none (they are staged beside it)."""
        with staged_directory(directory) as stage:
            self._write_files(stage)
        return {name: Path(directory) / name for name in FILES}

    def _write_files(self, directory: Path) -> None:
        paths = {name: directory / name for name in FILES}
        save_robot(self.nominal, paths["robot.yaml"])
        save_planes(self.planes, paths["planes.yaml"])
        unit = self.nominal.angle_unit
        save_touches(self.touches, paths["touches.csv"], angle_unit=unit, robot=self.nominal)
        save_touches(
            self.test_touches, paths["test_touches.csv"], angle_unit=unit, robot=self.nominal
        )
        save_joints(self.test_q, paths["test_joints.csv"], angle_unit=unit, robot=self.nominal)
        truth = {
            "actual_robot": robot_to_dict(self.actual),
            "induced_errors": {k: float(v) for k, v in self.induced_errors.items()},
            "planes": {
                k: {"normal": [float(c) for c in n], "offset": float(c0)}
                for k, (n, c0) in self.true_planes.items()
            },
            "false_triggers": [int(i) for i in np.flatnonzero(self.false_trigger)],
            "seed": self.spec.seed,
        }
        write_atomically(paths["truth.yaml"], yaml.safe_dump(truth, sort_keys=False))


def induce_errors(
    nominal: Robot, rng, length_error: float, angle_error: float, perturbed=None
) -> Robot:
    """The 'actual' robot: parameters perturbed uniformly within +-length/angle error; all of them
    (as in the paper) or only those named in ``perturbed``."""
    bound = np.where(nominal.is_length, length_error, angle_error)
    if perturbed is not None:
        unknown = set(perturbed) - set(nominal.parameter_names)
        if unknown:
            raise InputError(
                f"cannot perturb unknown parameter(s) {', '.join(sorted(unknown))} (the robot has "
                f"{', '.join(nominal.parameter_names)})",
                field="perturbed",
            )
        bound = bound * np.isin(nominal.parameter_names, list(perturbed))
    return nominal.with_parameters(nominal.parameters + rng.uniform(-bound, bound))


def _record(spec: SimulationSpec, q0, dq, s, rng):
    """The recorded joint readings of approaches that meet the plane at travel ``s``: the trigger
    (with repeatability) stops the probe at the next approach step, which then retracts in retract
    steps until it releases (a step of 0: where it triggers); or a false trigger fires early.
    Returns (readings, false)."""
    trigger = (
        s + rng.normal(0.0, spec.probe_repeatability, len(s)) if spec.probe_repeatability else s
    )
    step, retract = spec.probe_step, spec.probe_step * RETRACT_FRACTION
    if step > 0:
        stop = np.ceil(trigger / step) * step
        recorded = stop - (np.floor((stop - trigger) / retract) + 1) * retract
    else:  # an ideal probe: it records where it triggers
        recorded = np.array(trigger, dtype=float)
    false = rng.random(len(s)) < spec.false_trigger_rate
    recorded[false] = s[false] - rng.uniform(*spec.false_trigger_height, int(false.sum()))
    return q0 + recorded[:, None] * dq, false


def _probe_plane(spec: SimulationSpec, nominal: Robot, actual: Robot, normal, offset, count, rng):
    """Joint readings of ``count`` touches on one plane from random starts, and which of them are
    false triggers: a generator that yields a :class:`.approach.Request` for each draw of starts
    and is sent its approaches (see :func:`simulate_many`)."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    found_q, found_false = [], []
    for _ in range(200):
        starts = draw_starts(nominal, max(64, 8 * count), rng)
        q, false = _record(
            spec, *(yield Request(actual, n, offset, starts, spec.approach_range)), rng
        )
        found_q.append(q)
        found_false.append(false)
        if sum(map(len, found_q)) >= count:
            break
    q = np.concatenate(found_q)[:count] if found_q else np.empty((0, nominal.n_joints))
    if len(q) < count:
        raise InputError(
            f"could only place {len(q)} of {count} touches on plane n={n}, c={offset}: is it "
            "inside the workspace?",
            field="planes",
        )
    return q, np.concatenate(found_false)[:count]


def _probe_planned(
    spec: SimulationSpec, nominal: Robot, actual: Robot, normal, offset, planned, rng
):
    """Joint readings of touches at planned configurations (on the plane for the nominal model):
    each approach starts PLANNED_BACKOFF above the planned touch, along the normal; the few that
    the actual robot cannot complete within the joint limits are left out."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    q0 = planned - PLANNED_BACKOFF * approach_direction(nominal, planned, n)
    return _record(spec, *approach(nominal, actual, n, offset, q0), rng)


def _known_planes(spec: SimulationSpec) -> PlaneSet:
    """What the user is told about the planes."""
    known = {}
    for p in spec.planes:
        normal = np.asarray(p.normal, dtype=float) / np.linalg.norm(p.normal)
        known[p.label] = PlaneSpec(
            p.label,
            normal if p.normal_known else None,
            p.offset if p.offset_known and p.normal_known else None,
        )
    return PlaneSet(known, list(spec.gauges))


def simulate(spec: SimulationSpec = SimulationSpec()) -> SimulatedDataset:
    """Simulate a calibration data set as described by ``spec``: touches from random starts, or
    with ``design`` A / D / E at the configurations :func:`.design.plan_touches` plans on the
    nominal model (the planes' true poses as the user's approximate ones); test touches random."""
    (found,) = simulate_many([spec])
    if isinstance(found, Exception):
        raise found
    return found


def simulate_many(specs: Sequence[SimulationSpec]) -> list[SimulatedDataset | Exception]:
    """:func:`simulate` of every spec, each its own data set exactly (its own random stream), or in
    its place the error it raised; the approaches of all of them (every request on every plane)
    run together: one batch of kinematics passes per step of requests, per nominal robot."""
    robots: dict[str, Robot] = {}
    nominals, runs, found = [], [], [None] * len(specs)
    for spec in specs:
        if isinstance(spec.robot, str) and spec.robot not in robots:
            robots[spec.robot] = load_robot(spec.robot)
        nominals.append(robots[spec.robot] if isinstance(spec.robot, str) else spec.robot)
        runs.append(_simulation(spec, nominals[-1]))
    requests = {
        i: r for i in range(len(runs)) if (r := _advance(runs[i], None, found, i)) is not None
    }
    while requests:
        groups: dict[int, list[int]] = {}
        for i in requests:
            groups.setdefault(id(nominals[i]), []).append(i)
        answered = {}
        for members in groups.values():
            answered.update(
                zip(
                    members,
                    approach_many(nominals[members[0]], [requests[i] for i in members]),
                    strict=True,
                )
            )
        requests = {
            i: r for i in requests if (r := _advance(runs[i], answered[i], found, i)) is not None
        }
    return found


def _advance(run, answer, found: list, i: int) -> Request | None:
    """Send ``answer`` to the simulation ``run``: its next request, or None when it has ended
    (its data set or its error then in ``found[i]``)."""
    try:
        return run.send(answer)
    except StopIteration as end:
        found[i] = end.value
    except Exception as exc:  # a spec the simulator rejects fails alone, not its batch
        found[i] = exc
    return None


def with_compliance(robot: Robot, compliance: Sequence[tuple[int, float]]) -> Robot:
    """``robot`` with joint ``j``'s compliance ``c`` (rad per N m) for each ``(j, c)`` given (an
    InputError naming ``compliance`` where the robot has no masses or a joint is not one)."""
    if not compliance:
        return robot
    check_masses(robot)
    values = np.full(robot.n_joints, np.nan)
    for joint, value in compliance:
        (joint,) = compliant_joints(robot, [joint])
        values[joint - 1] = expect_number(value, field="compliance", minimum=0.0)
    return replace(robot, compliance=values)


def _simulation(spec: SimulationSpec, nominal: Robot):
    """The simulation of ``spec`` as a generator: it yields the approach requests of its random
    starts, is sent their approaches, and returns the data set."""
    check_size(
        spec.touches_per_plane,
        spec.test_touches_per_plane,
        len(spec.planes),
        spec.test_configurations,
    )
    rng = np.random.default_rng(spec.seed)
    actual = with_compliance(
        induce_errors(nominal, rng, spec.length_error, spec.angle_error, spec.perturbed),
        spec.compliance,
    )
    true_planes = {
        p.label: (np.asarray(p.normal, float) / np.linalg.norm(p.normal), float(p.offset))
        for p in spec.planes
    }
    planes = _known_planes(spec)
    plan = (
        None
        if spec.design == "random"
        else plan_touches(
            nominal,
            planes,
            spec.touches_per_plane * len(spec.planes),
            spec.noise_model(),
            spec.design,
            spec.design_candidates,
            int(rng.integers(2**31)),
            poses=true_planes,
        ).touches
    )
    per_plane = (
        spec.touches_per_plane + spec.test_touches_per_plane
        if plan is None
        else spec.test_touches_per_plane
    )
    cal, test = [], []
    for plane in spec.planes:
        if plan is not None:
            q, false = _probe_planned(
                spec,
                nominal,
                actual,
                plane.normal,
                plane.offset,
                plan.q[plan.labels == plane.label],
                rng,
            )
            cal.append((np.full(len(q), plane.label), _read(spec, q, rng), false))
        q, false = (
            (
                yield from _probe_plane(
                    spec, nominal, actual, plane.normal, plane.offset, per_plane, rng
                )
            )
            if per_plane
            else (np.empty((0, nominal.n_joints)), np.zeros(0, bool))
        )
        q = _read(spec, q, rng)
        split = spec.touches_per_plane if plan is None else 0
        order = rng.permutation(per_plane)
        for part, idx in ((cal, order[:split]), (test, order[split:])):
            if plan is None or part is test:
                part.append((np.full(len(idx), plane.label), q[np.sort(idx)], false[np.sort(idx)]))

    def stack(parts, source):
        return (
            TouchSet(
                np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), source
            ),
            np.concatenate([p[2] for p in parts]),
        )

    touches, false = stack(cal, "simulated touches")
    test_touches, _ = stack(test, "simulated test touches")
    lo, hi = nominal.joint_bounds
    test_q = rng.uniform(lo, hi, (spec.test_configurations, nominal.n_joints))
    return SimulatedDataset(
        spec,
        nominal,
        actual,
        planes,
        true_planes,
        touches,
        test_touches,
        test_q,
        false,
        rng.uniform(lo, hi, (spec.test_configurations, nominal.n_joints)),
    )


def _read(spec: SimulationSpec, q, rng):
    """The joint readings as recorded: with encoder noise."""
    return q + rng.normal(0.0, spec.encoder_noise, q.shape) if spec.encoder_noise else q


def paper_spec(*, gauge: bool = False, **overrides) -> SimulationSpec:
    """The paper's Sect. 5 simulation (3 base-aligned planes x 40 touches), optionally with a
    stepped gauge block: a plane ``Z2`` 200 mm above ``Z`` at a known distance."""
    spec = SimulationSpec(**overrides)
    if gauge:
        planes = spec.planes + (
            SimulatedPlane("Z2", (0.0, 0.0, 1.0), spec.planes[2].offset + 200.0),
        )
        spec = SimulationSpec(
            **{**spec.__dict__, "planes": planes, "gauges": (Gauge("Z", "Z2", 200.0),)}
        )
    return spec
