"""Simulator of the paper's data collection (Sect. 4-5).

An "actual" robot (nominal plus induced errors) touches each plane from random configurations
within its joint limits: the controller moves the probe toward the plane along its normal (a
resolved-rate line in joint space, planned on the nominal model) in steps until the trigger
fires, then retracts in steps of one tenth until it releases, and records the joint readings.
The recorded touch therefore lies up to one retract step off the plane (the paper's ~0.1 mm),
plus probe repeatability, encoder noise and optional false triggers.  Everything is seeded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .data import Gauge, PlaneSet, PlaneSpec, TouchSet, save_joints, save_planes, save_touches
from .errors import InputError
from .files import write_atomically
from .kinematics import Robot, forward_kinematics, joint_jacobian
from .robots import load_robot, robot_to_dict, save_robot

MAX_JOINT_SPEED = 0.01  # rad per mm of approach: slower approaches are too near a singularity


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
    seed: int = 0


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

    @property
    def induced_errors(self) -> dict[str, float]:
        return dict(zip(self.nominal.parameter_names, self.actual.parameters - self.nominal.parameters))

    def write(self, directory) -> dict[str, Path]:
        """Write the files a user brings (robot, planes, touches; angles in the robot file's unit)
        plus held-out touches and configurations and the truth, into ``directory``."""
        d = Path(directory)
        paths = {name: d / name for name in ("robot.yaml", "planes.yaml", "touches.csv", "test_touches.csv",
                                             "test_joints.csv", "truth.yaml")}
        save_robot(self.nominal, paths["robot.yaml"])
        save_planes(self.planes, paths["planes.yaml"])
        unit = self.nominal.angle_unit
        save_touches(self.touches, paths["touches.csv"], angle_unit=unit, robot=self.nominal)
        save_touches(self.test_touches, paths["test_touches.csv"], angle_unit=unit, robot=self.nominal)
        save_joints(self.test_q, paths["test_joints.csv"], angle_unit=unit, robot=self.nominal)
        truth = {"actual_robot": robot_to_dict(self.actual),
                 "induced_errors": {k: float(v) for k, v in self.induced_errors.items()},
                 "planes": {k: {"normal": [float(c) for c in n], "offset": float(c0)}
                            for k, (n, c0) in self.true_planes.items()},
                 "false_triggers": [int(i) for i in np.flatnonzero(self.false_trigger)],
                 "seed": self.spec.seed}
        write_atomically(paths["truth.yaml"], yaml.safe_dump(truth, sort_keys=False))
        return paths


def induce_errors(nominal: Robot, rng, length_error: float, angle_error: float, perturbed=None) -> Robot:
    """The 'actual' robot: parameters perturbed uniformly within +-length/angle error; all of them
    (as in the paper) or only those named in ``perturbed``."""
    bound = np.where(nominal.is_length, length_error, angle_error)
    if perturbed is not None:
        unknown = set(perturbed) - set(nominal.parameter_names)
        if unknown:
            raise InputError(f"cannot perturb unknown parameter(s) {', '.join(sorted(unknown))} (the robot has "
                             f"{', '.join(nominal.parameter_names)})", field="perturbed")
        bound = bound * np.isin(nominal.parameter_names, list(perturbed))
    return nominal.with_parameters(nominal.parameters + rng.uniform(-bound, bound))


def _probe_plane(spec: SimulationSpec, nominal: Robot, actual: Robot, normal, offset, count, rng):
    """Joint readings of ``count`` touches on one plane, and which of them are false triggers."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    lo, hi = nominal.joint_bounds
    found_q, found_false = [], []
    for _ in range(200):
        q0 = rng.uniform(lo, hi, (max(64, 8 * count), nominal.n_joints))
        height = forward_kinematics(actual, q0) @ n - offset
        q0 = q0[(height > spec.approach_range[0]) & (height < spec.approach_range[1])]
        if not len(q0):
            continue
        _, Jq = joint_jacobian(nominal, q0)
        dq = np.einsum("mjc,c->mj", np.linalg.pinv(Jq), -n)
        keep = np.linalg.norm(dq, axis=1) < MAX_JOINT_SPEED
        q0, dq = q0[keep], dq[keep]
        s = forward_kinematics(actual, q0) @ n - offset
        for _ in range(8):
            tips, Ja = joint_jacobian(actual, q0 + s[:, None] * dq)
            slope = np.einsum("c,mcj,mj->m", n, Ja, dq)
            s = s - (tips @ n - offset) / slope
        residual = forward_kinematics(actual, q0 + s[:, None] * dq) @ n - offset
        end = q0 + s[:, None] * dq
        ok = (np.abs(residual) < 1e-9) & (s > 0) & np.all((end >= lo) & (end <= hi), axis=1)
        q0, dq, s = q0[ok], dq[ok], s[ok]
        trigger = s + rng.normal(0.0, spec.probe_repeatability, len(s)) if spec.probe_repeatability else s
        step, retract = spec.probe_step, spec.probe_step / 10.0
        stop = np.ceil(trigger / step) * step
        recorded = stop - (np.floor((stop - trigger) / retract) + 1) * retract
        false = rng.random(len(s)) < spec.false_trigger_rate
        recorded[false] = s[false] - rng.uniform(*spec.false_trigger_height, int(false.sum()))
        found_q.append(q0 + recorded[:, None] * dq)
        found_false.append(false)
        if sum(map(len, found_q)) >= count:
            break
    q = np.concatenate(found_q)[:count] if found_q else np.empty((0, nominal.n_joints))
    if len(q) < count:
        raise InputError(f"could only place {len(q)} of {count} touches on plane n={n}, c={offset}: is it "
                         "inside the workspace?", field="planes")
    return q, np.concatenate(found_false)[:count]


def simulate(spec: SimulationSpec = SimulationSpec()) -> SimulatedDataset:
    """Simulate a calibration data set as described by ``spec``."""
    rng = np.random.default_rng(spec.seed)
    nominal = load_robot(spec.robot) if isinstance(spec.robot, str) else spec.robot
    actual = induce_errors(nominal, rng, spec.length_error, spec.angle_error, spec.perturbed)
    per_plane = spec.touches_per_plane + spec.test_touches_per_plane
    cal, test = [], []
    for plane in spec.planes:
        q, false = _probe_plane(spec, nominal, actual, plane.normal, plane.offset, per_plane, rng)
        q = q + rng.normal(0.0, spec.encoder_noise, q.shape) if spec.encoder_noise else q
        order = rng.permutation(per_plane)
        for part, idx in ((cal, order[:spec.touches_per_plane]), (test, order[spec.touches_per_plane:])):
            part.append((np.full(len(idx), plane.label), q[np.sort(idx)], false[np.sort(idx)]))

    def stack(parts, source):
        return (TouchSet(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), source),
                np.concatenate([p[2] for p in parts]))

    touches, false = stack(cal, "simulated touches")
    test_touches, _ = stack(test, "simulated test touches")
    lo, hi = nominal.joint_bounds
    known = {}
    for p in spec.planes:
        normal = np.asarray(p.normal, dtype=float) / np.linalg.norm(p.normal)
        known[p.label] = PlaneSpec(p.label, normal if p.normal_known else None,
                                   p.offset if p.offset_known and p.normal_known else None)
    true_planes = {p.label: (np.asarray(p.normal, float) / np.linalg.norm(p.normal), float(p.offset))
                   for p in spec.planes}
    return SimulatedDataset(spec, nominal, actual, PlaneSet(known, list(spec.gauges)), true_planes, touches,
                            test_touches, rng.uniform(lo, hi, (spec.test_configurations, nominal.n_joints)),
                            false)


def paper_spec(*, gauge: bool = False, **overrides) -> SimulationSpec:
    """The paper's Sect. 5 simulation (3 base-aligned planes x 40 touches), optionally with a
    stepped gauge block: a plane ``Z2`` 200 mm above ``Z`` at a known distance."""
    spec = SimulationSpec(**overrides)
    if gauge:
        planes = spec.planes + (SimulatedPlane("Z2", (0.0, 0.0, 1.0), spec.planes[2].offset + 200.0),)
        spec = SimulationSpec(**{**spec.__dict__, "planes": planes, "gauges": (Gauge("Z", "Z2", 200.0),)})
    return spec
