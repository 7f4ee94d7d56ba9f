"""Touch planning: candidates on the planes within the joint limits, plans that beat random
touches for their criterion, the plan command, and planned touches in the simulator."""

import numpy as np
import pytest

from planecal import cli
from planecal.experiments import metrics
from planecal.models.data import Gauge, PlaneSet, PlaneSpec, load_touches, save_planes
from planecal.models.design import plan_touches
from planecal.models.errors import InputError
from planecal.models.identifiability import identifiable_problem
from planecal.models.kinematics import forward_kinematics
from planecal.models.noise import NoiseModel
from planecal.models.robots import load_robot
from planecal.models.simulate import paper_spec, simulate

NOISE = NoiseModel(encoder=1e-5, retract_step=0.1)


def puma_planes(gauge=True) -> PlaneSet:
    planes = {"X": ([1, 0, 0], 500.0), "Y": ([0, 1, 0], 500.0), "Z": ([0, 0, 1], 0.0)}
    if gauge:
        planes["Z2"] = ([0, 0, 1], 200.0)
    return PlaneSet(
        {k: PlaneSpec(k, np.array(n, float), c) for k, (n, c) in planes.items()},
        [Gauge("Z", "Z2", 200.0)] if gauge else [],
    )


@pytest.fixture(scope="module")
def puma_plan():
    return plan_touches(load_robot("puma560-paper"), puma_planes(), 120, NOISE, "A", 1000, seed=0)


def test_planned_touches_lie_on_their_planes_within_the_joint_limits(puma_plan):
    robot, planes = load_robot("puma560-paper"), puma_planes()
    tips = forward_kinematics(robot, puma_plan.touches.q)
    for label, spec in planes.planes.items():
        on = puma_plan.touches.labels == label
        assert on.sum() >= 3
        assert np.abs(tips[on] @ spec.normal - spec.offset).max() <= 1e-6
    lo, hi = robot.joint_bounds
    assert np.all((puma_plan.touches.q >= lo) & (puma_plan.touches.q <= hi))
    assert len(puma_plan.touches) == 120 and len(set(puma_plan.chosen)) == 120


def test_a_optimal_plan_halves_the_cramer_rao_trace_of_random_touches(puma_plan):
    assert puma_plan.crb_trace <= 0.5 * puma_plan.random_crb_trace
    assert puma_plan.value == pytest.approx(puma_plan.crb_trace)
    assert puma_plan.scale_observable  # the gauge fixes it


@pytest.mark.parametrize("criterion", ["D", "E"])
def test_each_criterion_beats_random_touches_on_itself(criterion):
    plan = plan_touches(
        load_robot("puma560-paper"), puma_planes(), 60, NOISE, criterion, 300, seed=1
    )
    assert plan.value < np.min(plan.random_values)


def test_planning_refuses_planes_it_cannot_place_and_too_few_touches():
    robot = load_robot("puma560-paper")
    unplaced = PlaneSet({"X": PlaneSpec("X", np.array([1.0, 0, 0]), None)})
    with pytest.raises(InputError, match="normal and \\(approximate\\) offset"):
        plan_touches(robot, unplaced, 20, NOISE)
    with pytest.raises(InputError, match="cannot give each of the 4 planes 3"):
        plan_touches(robot, puma_planes(), 10, NOISE, candidates=100)


def test_plan_command_writes_the_plan_in_the_robots_angle_unit(tmp_path, capsys):
    planes_path = tmp_path / "planes.yaml"
    save_planes(puma_planes(gauge=False), planes_path)
    robot = load_robot("puma560-paper")
    out = tmp_path / "plan.csv"
    assert (
        cli.main(
            [
                "plan",
                "puma560-paper",
                "--planes",
                str(planes_path),
                "--touches",
                "30",
                "--candidates",
                "300",
                "--encoder-noise",
                "1e-5",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert all(len(line) <= 100 for line in printed.splitlines()), printed
    text = printed.replace("\n  ", " ")  # a line over 100 columns continues indented
    assert text.startswith("planned 30 touches (")
    assert "\nthe length scale is NOT observable from these planes: a gauge (two parallel " in text
    plan = load_touches(out, n_joints=6, angle_unit=robot.angle_unit)
    tips = forward_kinematics(robot, plan.q)
    for label, spec in puma_planes(gauge=False).planes.items():
        assert np.abs(tips[plan.labels == label] @ spec.normal - spec.offset).max() <= 1e-6
    assert (
        cli.main(
            [
                "plan",
                "puma560-paper",
                "--planes",
                str(planes_path),
                "--touches",
                "0",
                "-o",
                str(out),
            ]
        )
        == 2
    )
    assert "field '--touches'" in capsys.readouterr().err


def test_simulated_planned_touches_tighten_the_bound():
    """design = "A" in the simulator: the actual robot probes at the planned configurations (from
    50 mm above, along the normal), and the Cramér–Rao trace of what it records is below that of
    random touches."""
    traces = {}
    for design in ("random", "A"):
        spec = paper_spec(
            gauge=True,
            seed=3,
            touches_per_plane=15,
            encoder_noise=1e-5,
            design=design,
            design_candidates=300,
        )
        ds = simulate(spec)
        _, full, _ = identifiable_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane")
        traces[design] = metrics.cramer_rao_trace(
            full,
            ds.actual,
            ds.touches,
            ds.planes,
            {k: n for k, (n, _) in ds.true_planes.items()},
            spec.noise_model(),
        )
        assert (
            len(ds.touches) >= 0.9 * 60
        )  # a planned touch the actual robot would make beyond a joint limit is left out
    assert traces["A"] < 0.6 * traces["random"]
