"""The tip criteria of touch planning (I: mean, G: largest predicted tip variance over a task
region), sequential plans (given touches, a target tip RMS) and the observability indices,
checked against a computation of their own: standard DH kinematics, finite-difference
Jacobians, the point-to-plane Fisher information and the aligned tip covariance, written here
from their definitions, none of the planner's scoring."""

import numpy as np
import pytest

import planecal
from planecal import cli
from planecal.models import design
from planecal.models.data import (
    Gauge,
    PlaneSet,
    PlaneSpec,
    TouchSet,
    save_joints,
    save_planes,
    save_touches,
)
from planecal.models.design import plane_candidates
from planecal.models.errors import InputError
from planecal.models.noise import NoiseModel

ROBOT = planecal.load_robot("puma560-paper")
POSES = {"X": ([1, 0, 0], 500.0), "Y": ([0, 1, 0], 500.0), "Z": ([0, 0, 1], 0.0)}
POSES["Z2"] = ([0, 0, 1], 200.0)
OFFSET_COLUMN = {"X": 0, "Y": 1, "Z": 2, "Z2": 2}  # the gauge ties Z2's offset to Z's
ENCODER, STEP = 1e-5, 0.1
NOISE = NoiseModel(ENCODER, STEP)


def planes() -> PlaneSet:
    return PlaneSet(
        {k: PlaneSpec(k, np.array(n, float), c) for k, (n, c) in POSES.items()},
        [Gauge("Z", "Z2", 200.0)],
    )


# -- the independent computation --------------------------------------------------------------


def dh_tips(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Tips (..., m, 3) of a standard-DH chain, p (..., 24) = (a, d, alpha, theta offset) per
    link: one parameter vector, or a stack of them evaluated together."""
    p = np.asarray(p, dtype=float)
    T = np.tile(np.eye(4), (*p.shape[:-1], len(q), 1, 1))
    for j in range(q.shape[1]):
        a, d, alpha, offset = (p[..., 4 * j + i, None] for i in range(4))
        t = q[:, j] + offset
        ct, st = np.cos(t), np.sin(t)
        ca, sa = np.broadcast_to(np.cos(alpha), t.shape), np.broadcast_to(np.sin(alpha), t.shape)
        A = np.zeros((*t.shape, 4, 4))
        A[..., 0, :] = np.stack([ct, -st * ca, st * sa, a * ct], axis=-1)
        A[..., 1, :] = np.stack([st, ct * ca, -ct * sa, a * st], axis=-1)
        A[..., 2, 1:] = np.stack([sa, ca, np.broadcast_to(d, t.shape)], axis=-1)
        A[..., 3, 3] = 1.0
        T = T @ A
    return T[..., :3, 3]


P0 = ROBOT.parameters
LENGTHS = np.isin(np.arange(24) % 4, [0, 1])
REACH = np.abs(P0[LENGTHS]).sum()
SCALE = np.where(LENGTHS, 1.0, 1.0 / REACH)  # lengths, angles times the reach


def jacobian(q: np.ndarray, scale=SCALE, h: float = 1e-6) -> np.ndarray:
    """d tip / d parameter (m, 3, 24) per unit of ``scale``, by central differences (the 48
    perturbed chains evaluated as one stack)."""
    steps = np.diag(h * np.asarray(scale, dtype=float))
    columns = (dh_tips(P0 + steps, q) - dh_tips(P0 - steps, q)) / (2 * h)  # (24, m, 3)
    return np.moveaxis(columns, 0, 2)


def fisher(labels, q) -> tuple[np.ndarray, np.ndarray]:
    """The whitened point-to-plane Jacobian [parameters | offsets] and its unwhitened parameter
    block with the offsets projected out."""
    normals = np.array([POSES[label][0] for label in labels], float)
    rows = np.einsum("mk,mkp->mp", normals, jacobian(q))
    joints = jacobian(q, np.ones(24))[:, :, 3::4]  # d tip / d joint angle = d / d theta offset
    variance = ENCODER**2 * np.sum(np.einsum("mk,mkj->mj", normals, joints) ** 2, 1) + STEP**2 / 12
    offsets = np.zeros((len(q), 3))
    offsets[np.arange(len(q)), [OFFSET_COLUMN[label] for label in labels]] = -1.0
    Q, _ = np.linalg.qr(offsets)
    return np.hstack([rows, offsets]) / np.sqrt(variance)[:, None], rows - Q @ (Q.T @ rows)


_REGION_JACOBIANS: dict[bytes, np.ndarray] = {}


def region_jacobian(region_q: np.ndarray) -> np.ndarray:
    """``jacobian(region_q)`` as (3 m, 24), computed once per region: the tests score many
    designs on the same region."""
    key = np.ascontiguousarray(region_q, dtype=float).tobytes()
    if key not in _REGION_JACOBIANS:
        _REGION_JACOBIANS[key] = jacobian(region_q).reshape(-1, 24)
    return _REGION_JACOBIANS[key]


def tip_ms(labels, q, region_q) -> float:
    """Predicted mean squared tip error over ``region_q``: the covariance of the identifiable
    part of the parameters (pseudo-inverse of the offsets' Schur complement), the tip errors it
    makes with the alignment's moves (a translation, the unidentifiable directions) projected
    out; the trace of G C G' summed elementwise, not formed."""
    H, _ = fisher(labels, q)
    F = H.T @ H
    S = F[:24, :24] - F[:24, 24:] @ np.linalg.solve(F[24:, 24:], F[24:, :24])
    w, E = np.linalg.eigh(S)
    kept = w > 1e-10 * w.max()
    covariance = (E[:, kept] / w[kept]) @ E[:, kept].T
    T = region_jacobian(region_q)
    moves = np.hstack([np.tile(np.eye(3), (len(region_q), 1)), T @ E[:, ~kept]])
    U, s, _ = np.linalg.svd(moves, full_matrices=False)
    U = U[:, s > 1e-6 * s[0]]
    G = T - U @ (U.T @ T)
    return float(np.einsum("ij,ij->", G @ covariance, G) / len(region_q))


def random_designs(designs: int, count_per_plane: int, rng) -> list[tuple[np.ndarray, np.ndarray]]:
    """``designs`` random designs of ``count_per_plane`` touches a plane: independent random
    reachable touches of each plane (drawn together, each from its own random start), dealt
    out ``count_per_plane`` to a design."""
    drawn = {
        label: plane_candidates(ROBOT, normal, offset, designs * count_per_plane, rng)
        for label, (normal, offset) in POSES.items()
    }
    labels = np.repeat(list(POSES), count_per_plane)
    return [
        (
            labels,
            np.vstack([q[k * count_per_plane : (k + 1) * count_per_plane] for q in drawn.values()]),
        )
        for k in range(designs)
    ]


@pytest.fixture(scope="module")
def default_plan():
    return planecal.plan(ROBOT, planes(), 120, noise=NOISE)


def unwrapped(text: str) -> str:
    """A summary with its lines checked to be within 100 columns and each continuation (a line
    indented two columns) joined to the line it continues."""
    assert all(len(line) <= 100 for line in text.splitlines()), text
    return text.replace("\n  ", " ")


# -- the tests ----------------------------------------------------------------------------------


def test_default_plan_predicts_the_tip_better_than_random_touches(default_plan):
    """I is the default; its 120 touches predict a tip RMS over fresh configurations spread over
    the joint limits of at most 0.8 of random touches' (mean of 20 random designs, 30 a plane),
    and the planner's own figure is the independent one on its region."""
    plan = default_plan.design
    assert plan.criterion == "I" and len(default_plan.touches) == 120
    rng = np.random.default_rng(7)
    lo, hi = ROBOT.joint_bounds
    region = rng.uniform(lo, hi, (1000, 6))
    planned = np.sqrt(tip_ms(default_plan.touches.labels, default_plan.touches.q, region))
    random = np.mean([np.sqrt(tip_ms(*design, region)) for design in random_designs(20, 30, rng)])
    assert planned <= 0.8 * random
    own = np.sqrt(tip_ms(default_plan.touches.labels, default_plan.touches.q, plan.region.q))
    assert plan.tip_rms == pytest.approx(own, rel=1e-4)
    assert plan.tip_rms < 0.85 * plan.random_tip_rms and plan.tip_max < plan.random_tip_max
    assert plan.scale_observable


def test_observability_indices_are_those_of_the_scaled_identification_jacobian(default_plan):
    """Borm & Menq's O1 and Sun & Hollerbach's O2, O3, O4 of the plan's parameter Jacobian (scaled
    units, the offsets projected out) on its identifiable rank."""
    _, J = fisher(default_plan.touches.labels, default_plan.touches.q)
    s = np.linalg.svd(J, compute_uv=False)
    s = s[s > 1e-6 * s[0]]
    found = default_plan.design.observability
    assert found["O1"] == pytest.approx(np.prod(s ** (1 / len(s))) / np.sqrt(120), rel=1e-4)
    assert found["O2"] == pytest.approx(s[-1] / s[0], rel=1e-4)
    assert found["O3"] == pytest.approx(s[-1], rel=1e-4)
    assert found["O4 (noise amplification)"] == pytest.approx(s[-1] ** 2 / s[0], rel=1e-4)
    text = unwrapped(default_plan.summary())
    assert "Borm & Menq" in text and "Sun & Hollerbach" in text
    assert "predicted tip RMS over the task region" in text and " mm (max " in text


@pytest.mark.parametrize("criterion", design.CRITERIA)
def test_the_summary_gives_each_criterion_with_its_unit(criterion):
    """I and G are predicted squared tip errors (the squares of the tip RMS and maximum, in the
    robot's length unit squared), A the Cramér–Rao trace and E its largest eigenvalue (scaled
    units squared), D a log-determinant with no unit; the repr gives the same."""
    from planecal.models.formatting import format_number

    plan = planecal.plan(ROBOT, planes(), 30, candidates=200, criterion=criterion, noise=NOISE)
    d = plan.design
    expected = {"I": d.tip_rms**2, "G": d.tip_max**2, "A": d.crb_trace}.get(criterion)
    if expected is not None:
        assert d.value == pytest.approx(expected, rel=1e-9)
    what = {
        "I": "mean predicted squared tip error over the task region",
        "G": "largest predicted squared tip error over the task region",
        "A": "trace of the identifiable combinations' covariance, angles times reach",
        "D": "log-determinant of the identifiable combinations' covariance in mm^2, angles "
        "times reach",
        "E": "largest eigenvalue of the identifiable combinations' covariance, angles times reach",
    }[criterion]
    unit = "" if criterion == "D" else " mm^2"
    planned, random = format_number(d.value), format_number(np.mean(d.random_values))
    assert (
        f"criterion {criterion} ({what}): planned {planned}{unit}, random {random}{unit} (mean "
        "of 20 random designs of 30 touches spread evenly over the planes)\n"
    ) in unwrapped(plan.summary())
    assert repr(plan).endswith(
        f"criterion {criterion}: planned {planned}{unit}, random {random}{unit})"
    )


def test_each_candidates_i_and_g_score_is_its_exact_rank_one_update():
    """The vectorised scores against inverting each updated information: I for every row, G for
    its shortlist (the others are never preferred)."""
    rng = np.random.default_rng(0)
    r, d, m = 5, 7, 60
    U = rng.normal(size=(m, d))
    F = U[:20].T @ U[:20]
    C = np.linalg.inv(F)
    region = design.Region(np.zeros((30, 6)), rng.normal(size=(30, 3, r)), "test")
    exact_i, exact_g = [], []
    for u in U:
        Cu = np.linalg.inv(F + np.outer(u, u))[:r, :r]
        exact_i.append(np.trace(region.W @ Cu))
        exact_g.append(max(np.trace(G @ Cu @ G.T) for G in region.G))
    base = np.trace(region.W @ C[:r, :r])
    assert design._scores(C, U, r, "I", region) + base == pytest.approx(exact_i, rel=1e-9)
    g = design._scores(C, U, r, "G", region)
    listed = np.isfinite(g)
    assert listed.sum() == min(design.G_SHORTLIST, m)
    assert g[listed] == pytest.approx(np.array(exact_g)[listed], rel=1e-9)


def test_g_plan_lowers_the_largest_tip_variance_below_random_touches():
    plan = planecal.plan(ROBOT, planes(), 60, criterion="G", candidates=400, seed=1, noise=NOISE)
    assert plan.design.value < np.min(plan.design.random_values)
    assert plan.design.tip_max < plan.design.random_tip_max
    assert plan.design.value == pytest.approx(plan.design.tip_max**2)


def test_a_region_from_a_csv_is_the_task_region(tmp_path, capsys):
    """``region=`` a CSV of configurations (the robot's angle unit): the plan's region, its
    source named; too few configurations or the wrong joints are refused naming the region (and
    the CSV, where they were read from one)."""
    rng = np.random.default_rng(3)
    lo, hi = ROBOT.joint_bounds
    q = rng.uniform(lo, hi, (40, 6))
    path = tmp_path / "region.csv"
    save_joints(q, path, angle_unit=ROBOT.angle_unit, robot=ROBOT)
    plan = planecal.plan(ROBOT, planes(), 40, candidates=200, region=path, noise=NOISE)
    assert plan.design.region.q == pytest.approx(q, abs=1e-12)
    assert str(path) in plan.design.region.source
    own = np.sqrt(tip_ms(plan.touches.labels, plan.touches.q, q))
    assert plan.design.tip_rms == pytest.approx(own, rel=1e-4)
    with pytest.raises(InputError, match="field 'region'.*got 5"):
        planecal.plan(ROBOT, planes(), 40, candidates=200, region=q[:5])
    with pytest.raises(InputError, match="field 'region'.*6 joints"):
        planecal.plan(ROBOT, planes(), 40, candidates=200, region=q[:, :4])
    given = planecal.plan(ROBOT, planes(), 40, candidates=200, region=q, noise=NOISE)
    assert given.design.region.source == "40 configurations given"
    assert given.design.tip_rms == pytest.approx(plan.design.tip_rms, rel=1e-9)
    few = tmp_path / "few.csv"
    save_joints(q[:5], few, angle_unit=ROBOT.angle_unit, robot=ROBOT)
    with pytest.raises(InputError, match="field 'region'.*got 5") as refused:
        planecal.plan(ROBOT, planes(), 40, candidates=200, region=few)
    assert refused.value.file == str(few) and str(refused.value).startswith(f"{few}, field")
    planes_path = tmp_path / "planes.yaml"
    save_planes(planes(), planes_path)
    argv = ["plan", "puma560-paper", "--planes", str(planes_path), "--touches", "40"]
    argv += ["--candidates", "200", "--region", str(few), "-o", str(tmp_path / "p.csv")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert f"{few}, field '--region': expected 10 to 100000 configurations" in err


def test_given_touches_are_the_starting_information():
    """The next touches after those recorded: the plan's predicted tip RMS is that of all of them
    together, it needs no minimum per plane the given ones already meet, and it beats random
    next touches; a given touch on an unknown plane is refused."""
    first = planecal.plan(ROBOT, planes(), 40, candidates=300, seed=2, noise=NOISE)
    nxt = planecal.plan(ROBOT, planes(), 8, candidates=300, given=first.touches, noise=NOISE)
    assert nxt.design.given == 40 and len(nxt.touches) == 8
    labels = np.concatenate([first.touches.labels, nxt.touches.labels])
    q = np.vstack([first.touches.q, nxt.touches.q])
    assert nxt.design.tip_rms == pytest.approx(
        np.sqrt(tip_ms(labels, q, nxt.design.region.q)), rel=1e-4
    )
    alone = np.sqrt(tip_ms(first.touches.labels, first.touches.q, nxt.design.region.q))
    assert nxt.design.tip_rms < nxt.design.random_tip_rms < alone
    stray = TouchSet(np.array(["W"] * 3), first.touches.q[:3], "recorded.csv")
    with pytest.raises(InputError, match="field 'given'.*plane 'W'"):
        planecal.plan(ROBOT, planes(), 8, candidates=300, given=stray)


def test_until_rms_adds_touches_until_the_target_or_says_it_was_not_reached():
    first = planecal.plan(ROBOT, planes(), 40, candidates=400, noise=NOISE)
    target = 0.7 * first.design.tip_rms
    more = planecal.plan(
        ROBOT, planes(), candidates=400, given=first.touches, until_rms=target, noise=NOISE
    )
    assert more.design.reached and more.design.tip_rms <= target
    needed = len(more.touches)
    labels = np.concatenate([first.touches.labels, more.touches.labels])
    q = np.vstack([first.touches.q, more.touches.q])
    assert np.sqrt(tip_ms(labels, q, more.design.region.q)) <= target * (1 + 1e-4)
    # the fewest that reach it: a plan of one touch fewer does not, of as many is this one
    fewer, same = (
        planecal.plan(ROBOT, planes(), n, candidates=400, given=first.touches, noise=NOISE)
        for n in (needed - 1, needed)
    )
    assert needed > 1 and fewer.design.tip_rms > target
    assert same.design.tip_rms == pytest.approx(more.design.tip_rms, rel=1e-12)
    reached = f"{needed} touches after the 40 given reach the predicted tip RMS target"
    assert reached in unwrapped(str(more))
    capped = planecal.plan(
        ROBOT, planes(), 30, candidates=400, given=first.touches, until_rms=1e-4, noise=NOISE
    )
    assert capped.design.reached is False and len(capped.touches) == 30
    assert "is NOT reached: the cap of 30 touches" in unwrapped(capped.summary())
    done = planecal.plan(ROBOT, planes(), candidates=400, given=first.touches, until_rms=1.0)
    assert len(done.touches) == 0 and done.design.reached
    already = "the 40 given touches already reach the predicted tip RMS target 1 mm"
    assert already in unwrapped(str(done))
    with pytest.raises(InputError, match="field 'until_rms'"):
        planecal.plan(ROBOT, planes(), 30, until_rms=0.0)
    with pytest.raises(InputError, match="field 'touches'.*until_rms"):
        planecal.plan(ROBOT, planes())


def test_plan_command_with_given_touches_and_a_target(tmp_path, capsys):
    planes_path, given_path = tmp_path / "planes.yaml", tmp_path / "given.csv"
    save_planes(planes(), planes_path)
    first = planecal.plan(ROBOT, planes(), 40, candidates=300, noise=NOISE)
    save_touches(first.touches, given_path, angle_unit=ROBOT.angle_unit)
    out = tmp_path / "next.csv"
    target = f"{0.8 * first.design.tip_rms:.6g}"
    argv = ["plan", "puma560-paper", "--planes", str(planes_path), "--candidates", "300"]
    argv += ["--given", str(given_path), "--until-rms", target, "--encoder-noise"]
    argv += [repr(float(np.degrees(ENCODER))), "--probe-step", "0.1", "-o", str(out)]
    assert cli.main(argv) == 0
    text = unwrapped(capsys.readouterr().out)
    planned = planecal.load_touches(out, ROBOT, min_per_plane=0)
    assert text.startswith(f"planned {len(planned)} touches after the 40 given")
    assert f"{len(planned)} touches after the 40 given reach the predicted tip RMS target" in text
    assert cli.main([*argv[:-2], "--until-rms", "-1", "-o", str(out)]) == 2
    assert "field '--until-rms'" in capsys.readouterr().err
    assert cli.main(["plan", "puma560-paper", "--planes", str(planes_path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "field '--touches'" in err and "--until-rms" in err
