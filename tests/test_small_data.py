"""Small data sets: the MAP fit with the per-class prior scales, the model chosen by
cross-validation
on held-out touches, and what the summary says about held-out error.  The hard case is a long
redundant chain (15 revolute joints, 63 parameters) touching one table of unknown pose ~25 times."""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest

import planecal
from planecal import cli, solvers
from planecal.calibration import findings, report
from planecal.calibration.flow import ImplausibleResultError
from planecal.calibration.second_start import compare_starts
from planecal.experiments.metrics import plane_deviations, rms
from planecal.models.build import build_problem
from planecal.models.kinematics import make_robot
from planecal.models.planes import fit_planes
from planecal.models.priors import PriorScales, prior_ridge
from planecal.models.simulate import SimulatedPlane, SimulationSpec, paper_spec, simulate
from planecal.solvers.base import DEFAULT_SOLVER

PRIOR_SCALES_ALLOWED = 3.0  # identified errors stay within this many prior scales


def long_chain() -> planecal.Robot:
    links = [
        {
            "a": 60.0 + 5.0 * (i % 3),
            "d": 30.0 * (i % 2),
            "alpha": np.pi / 2 * (-1) ** (i + 1),
            "theta": 0.0,
        }
        for i in range(15)
    ]
    return make_robot(
        "chain15", "dh", links, tool=[0.0, 0.0, 50.0], joint_limits=[[-1.2, 1.2]] * 15
    )


def table_case(touches: int, seed: int):
    """One table of unknown pose; encoder noise 1e-4 rad and the probe's 0.1 mm retract steps."""
    spec = SimulationSpec(
        robot=long_chain(),
        planes=(SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False),),
        touches_per_plane=touches,
        test_touches_per_plane=100,
        encoder_noise=1e-4,
        seed=seed,
    )
    return simulate(spec)


@functools.cache
def _calibrated(touches: int, seed: int, solver: str):
    ds = table_case(touches, seed)
    return ds, planecal.calibrate(ds.nominal, ds.planes, ds.touches, solver=solver)


def calibrated_table_case(touches: int, seed: int, solver: str = DEFAULT_SOLVER):
    """``table_case(touches, seed)`` and ``planecal.calibrate``'s default fit of it (on
    ``solver``), computed once per session: several tests, here and in other modules, read the
    same calibration and none changes it."""
    return _calibrated(touches, seed, solver)


def held_out_rms(robot, ds) -> float:
    """RMS distance of the test touches from the table fitted to the calibration touches with
    ``robot``."""
    return rms(plane_deviations(robot, ds.test_touches, fit_planes(robot, ds.planes, ds.touches)))


@pytest.mark.parametrize(
    "touches, seed, solver",
    [(21, 0, "lm"), (21, 0, "huber"), (21, 0, "hopfield"), (29, 1, "lm"), (29, 1, "huber")],
)
def test_default_on_a_long_chain_never_predicts_worse_than_nominal(touches, seed, solver):
    """huber and hopfield too.  Before its singular-step and degrees-of-freedom fixes (63
    parameters, ~25 touches) huber refused all nine such sets (21-29 touches, 3 seeds) as
    implausible; hopfield, capped at 10 outer iterations, failed the MAP fit's folds on two, kept
    the nominal model and was refused.  hopfield runs on the smaller set only: a leave-one-out
    choice solves it once per fold and candidate, and a hopfield held to fewer outer iterations
    fails on either set."""
    ds, calibration = calibrated_table_case(touches, seed, solver)
    selection = calibration.selection
    assert (
        selection is not None
        and selection.scheme == "leave-one-out"
        and selection.n_held == touches
    )
    assert selection.held_rms[selection.chosen] <= selection.held_rms[0]  # nominal is candidate 0
    robot = calibration.result.robot
    assert held_out_rms(robot, ds) <= held_out_rms(ds.nominal, ds)
    scales = PriorScales().per_parameter(ds.nominal)
    assert (
        np.abs(robot.parameters - ds.nominal.parameters).max(initial=0.0)
        <= PRIOR_SCALES_ALLOWED * scales.max()
    )
    assert np.all(np.abs(robot.parameters - ds.nominal.parameters) <= PRIOR_SCALES_ALLOWED * scales)
    summary = report.summary(findings.build(calibration, refit=False))
    assert "model chosen by leave-one-out cross-validation" in summary and "held-out RMS" in summary


def test_the_minimal_set_overfits_the_long_chain_where_the_map_fit_does_not():
    """A 15-joint chain touching one table, the reason for the default: least squares on the minimal
    identifiable set predicts the held-out touches worse than the nominal model."""
    ds = table_case(25, 2)
    with pytest.raises(
        ImplausibleResultError, match="plane residual RMS"
    ):  # the gate refuses it ...
        planecal.calibrate(ds.nominal, ds.planes, ds.touches, free="identifiable")
    minimal = planecal.calibrate(
        ds.nominal,
        ds.planes,
        ds.touches,
        free="identifiable",  # ... rightly
        accept_implausible=True,
    ).result.robot
    mapped = planecal.calibrate(ds.nominal, ds.planes, ds.touches, prior=True).result.robot
    assert held_out_rms(minimal, ds) > held_out_rms(ds.nominal, ds) > held_out_rms(mapped, ds)


def test_lambda_is_noise_over_prior_scale_squared_in_scaled_unknowns():
    robot = long_chain()
    ds = table_case(8, 3)
    problem = build_problem(robot, ds.planes, ds.touches, free=["a1", "alpha2", "tool_z"])
    ridge = prior_ridge(problem, 0.05, PriorScales(length=2.0, angle=0.01, tool=4.0))
    # x = dp / param_scale: a length unknown is in mm, an angle one in rad * reach
    assert ridge == pytest.approx(
        {
            "a1": (0.05 / 2.0) ** 2,
            "alpha2": (0.05 / (0.01 * robot.reach)) ** 2,
            "tool_z": (0.05 / 4.0) ** 2,
        }
    )


def _chain_files(tmp_path, touches=20, seed=4):
    ds = table_case(touches, seed)
    paths = ds.write(tmp_path / "chain")
    return [str(paths[name]) for name in ("robot.yaml", "touches.csv")] + [
        "--planes",
        str(paths["planes.yaml"]),
    ]


def test_every_parameter_free_is_well_posed_under_a_ridge_or_the_prior(tmp_path, capsys):
    files = _chain_files(tmp_path)
    # well posed, not refused as "fewer residuals than unknowns"; this strong a ridge leaves a
    # residual far
    # above the touch noise, which the plausibility gate refuses: accepted here to see the fit
    assert cli.main(["calibrate", *files, "--free", "all", "--ridge", "1"]) != 0
    assert "plane residual RMS" in capsys.readouterr().err
    assert (
        cli.main(["calibrate", *files, "--free", "all", "--ridge", "1", "--accept-implausible"])
        == 0
    )
    # only the directions the touches identify are counted (63 free, most of them unidentifiable
    # here); the summary's lines wrap at 100 columns
    out = " ".join(capsys.readouterr().out.split())
    assert re.search(
        r"identified \d+ of the 63 robot parameters' directions, \d+ weakly identified, \d+ "
        r"unidentifiable",
        out,
    )
    assert re.search(r"fitted 63 of the 63 parameters with a ridge: \d+ of their directions", out)
    assert cli.main(["calibrate", *files, "--free", "all", "--prior", "--noise", "0.05"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert (
        "fitted 63 of the 63 parameters under the prior (MAP)" in out
        and "noise sigma 0.05 mm (declared)" in out
    )
    assert cli.main(["calibrate", *files, "--prior"]) == 0
    assert "(assumed, the paper's probe accuracy" in " ".join(capsys.readouterr().out.split())
    assert cli.main(["calibrate", *files, "--prior", "--ridge", "1"]) != 0
    assert "give --prior or --ridge, not both" in capsys.readouterr().err


def test_report_cross_validates_small_data_by_leaving_one_out(tmp_path, capsys):
    files = _chain_files(tmp_path, touches=12)
    assert cli.main(["calibrate", *files, "--report", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "cross-validated (12 folds) held-out RMS" in out and "(12 of 12 touches held out)" in out
    text = (tmp_path / "r" / "report.md").read_text()
    assert "## Model" in text and "| nominal model |" in text


def test_paper_size_data_says_why_no_held_out_error_was_measured(capsys, tmp_path):
    ds = simulate(paper_spec(gauge=True, encoder_noise=1e-5, seed=5))
    paths = ds.write(tmp_path / "paper")
    assert (
        cli.main(
            [
                "calibrate",
                str(paths["robot.yaml"]),
                str(paths["touches.csv"]),
                "--planes",
                str(paths["planes.yaml"]),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    # 22 robot parameters (Hayati's beta2 in, d2 held) + 3 plane offsets
    assert "held-out error not measured: 160 residuals for 25 unknowns are enough data" in out
    assert "model chosen by" not in out


def test_a_second_start_runs_only_for_large_problems_and_the_lower_minimum_is_kept():
    _, calibration = calibrated_table_case(21, 0)
    starts = calibration.starts
    assert starts is not None and all(np.isfinite(starts.costs))
    assert calibration.result.cost == pytest.approx(
        min(starts.costs), rel=1e-6
    )  # one minimum: kept the first
    assert "second start" in report.summary(findings.build(calibration, refit=False))

    problem = calibration.problem
    early = solvers.get_solver("lm", gtol=1.0).solve(
        problem
    )  # stops where it starts, above the minimum
    assert early.ok
    kept, starts = compare_starts(solvers.get_solver("lm"), problem, early, PriorScales())
    assert (
        starts.kept == 1
        and kept.cost < early.cost
        and starts.spread == pytest.approx(early.cost - kept.cost)
    )
    assert "several minima" in starts.describe()

    paper = simulate(paper_spec(gauge=True, encoder_noise=1e-5, seed=5))
    assert planecal.calibrate(paper.nominal, paper.planes, paper.touches).starts is None


def test_an_exact_nominal_robot_is_not_made_worse_and_normal_consistency_needs_no_length_noise(
    capsys, tmp_path
):
    spec = SimulationSpec(
        robot=long_chain(),
        planes=(SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False),),
        touches_per_plane=21,
        encoder_noise=1e-4,
        length_error=0.0,
        angle_error=0.0,
        seed=6,
    )
    ds = simulate(spec)
    touches = ds.touches.subset(np.arange(12))
    for formulation in ("point-to-plane", "normal-consistency"):
        calibration = planecal.calibrate(ds.nominal, ds.planes, touches, formulation=formulation)
        selection = calibration.selection
        assert selection.held_rms[selection.chosen] <= selection.held_rms[0]
    # normal-consistency has no MAP candidate here (too few residuals to estimate their noise) and
    # the
    # minimal set fits the noise: the nominal model, with no unknowns at all, is solved by no
    # back-end
    assert (
        selection.names[selection.chosen] == "nominal model"
        and "no MAP candidate" in selection.note
    )
    np.testing.assert_array_equal(calibration.result.robot.parameters, ds.nominal.parameters)
    assert "fitted no parameter: the nominal model" in report.summary(
        findings.build(calibration, refit=False)
    )
    paths = ds.write(tmp_path / "exact")
    code = cli.main(
        [
            "calibrate",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            "--formulation",
            "normal-consistency",
            "--prior",
            "--noise",
            "0.1",
        ]
    )
    assert (
        code != 0
        and "--noise is a length, but normal-consistency residuals are not"
        in capsys.readouterr().err
    )


@pytest.mark.parametrize(
    "robot, planes, touches, seed, significant",
    [
        (
            "ur5",
            1,
            6,
            1,
            False,
        ),  # 6 touches of one plane: the MAP fit's held-out gain is within their scatter
        # a plain paired t over the 6 touches calls this gain significant (2.55 > 2.02), but on 20
        # fresh touches
        # of the plane the MAP fit is worse than the nominal robot (7.98 mm against 7.35)
        ("ur5", 1, 6, 0, False),
        (
            "puma560-paper",
            2,
            12,
            1,
            True,
        ),  # 24 touches of two planes: the gain is many times its scatter
    ],
)
def test_the_summary_says_whether_the_chosen_models_held_out_gain_is_significant(
    robot, planes, touches, seed, significant
):
    from dataclasses import replace

    from planecal.calibration.flow import calibrate

    exact = {"encoder_noise": 0.0, "test_touches_per_plane": 20} if seed == 0 else {}
    spec = paper_spec(robot=robot, touches_per_plane=touches, seed=seed, **exact)
    ds = simulate(
        replace(
            spec,
            planes=(SimulatedPlane("Z", (0.0, 0.0, 1.0), 0.0),)
            if planes == 1
            else spec.planes[:planes],
        )
    )
    selection = calibrate(ds.nominal, ds.planes, ds.touches).selection
    assert selection.chosen and selection.gain.significant is significant
    assert ("not significant" in selection.describe("mm")) is not significant


def test_the_gain_test_corrects_for_folds_refitted_on_shared_touches():
    from planecal.calibration.model_choice import Gain

    rng = np.random.default_rng(0)
    nominal, loo = 2.0 + rng.normal(0.0, 0.1, 30), np.arange(30)
    assert Gain.of(nominal, nominal - 1.0, loo).significant  # a gain well above its scatter
    assert not Gain.of(nominal, nominal + rng.normal(0, 0.5, 30), loo).significant  # one within it
    # leave-one-out of n touches: the folds overlap in n - 2 of n - 1 training touches, and the
    # variance of the mean gain is (1/n + 1/(n - 1)) s^2 where a plain paired t takes s^2 / n
    gains = rng.normal(0.3, 1.0, 12)
    chosen = np.sqrt(nominal[:12] ** 2 - gains)
    plain = gains.mean() / (gains.std(ddof=1) / np.sqrt(12))
    assert Gain.of(nominal[:12], chosen, np.arange(12)).t == pytest.approx(
        plain / np.sqrt(1 + 12 / 11)
    )
    # a fold holds one touch of each plane: the fold, not the touch, is the unit; never-held touches
    # (-1) count in the training size only, and one fold cannot measure a gain
    folds = np.r_[np.arange(6), np.arange(6), [-1, -1]]
    gain = Gain.of(np.r_[nominal[:12], 1.0, 1.0], np.r_[nominal[:12] - 0.1, np.nan, np.nan], folds)
    assert (gain.n, gain.folds) == (12, 6)
    one = Gain.of(nominal[:4], nominal[:4] - 0.5, np.array([0, 0, -1, -1]))
    assert not one.significant and "1 fold cannot measure it" in one.describe()


def test_the_written_robot_records_the_model_choice_and_whether_its_gain_is_significant(tmp_path):
    """The caution travels with the robot file: its provenance says which model cross-validation
    chose and whether the held-out gain over the nominal robot is significant."""
    from dataclasses import replace

    import yaml

    spec = paper_spec(
        robot="ur5", touches_per_plane=6, seed=0, encoder_noise=0.0, test_touches_per_plane=20
    )
    ds = simulate(replace(spec, planes=(SimulatedPlane("Z", (0.0, 0.0, 1.0), 0.0),)))
    paths = ds.write(tmp_path / "one_plane")
    out = tmp_path / "calibrated.yaml"
    assert (
        cli.main(
            [
                "calibrate",
                str(paths["robot.yaml"]),
                str(paths["touches.csv"]),
                "--planes",
                str(paths["planes.yaml"]),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    choice = yaml.safe_load(out.read_text())["provenance"]["fit"]["model_choice"]
    assert choice["scheme"] == "leave-one-out" and choice["held_out_touches"] == 6
    # a MAP candidate (the default prior's or one with the prior from the data), the lowest
    # held-out RMS of all, its gain not significant on six held-out touches
    chosen = choice["chosen"]
    assert chosen.startswith("MAP fit") and choice["gain_significant"] is False
    assert choice["held_out_rms"][chosen] == min(choice["held_out_rms"].values())
    assert choice["held_out_rms"][chosen] < choice["held_out_rms"]["nominal model"]
    planecal.load_robot(out)  # still a robot file


@pytest.mark.parametrize("robot,seed", [("ur5", 1), ("ur5", 4), ("puma560-paper", 2)])
def test_a_robust_fit_of_eight_sound_touches_a_plane_is_not_refused(robot, seed):
    """huber's threshold comes from its residuals, which a fit of nearly as many unknowns as
    touches leaves far smaller than the noise; uncorrected for that, sound touches were set apart
    as outliers and the calibration refused as implausible (8 of 36 sets of 8, 10 and 12 touches
    a plane on UR5 and PUMA, these three among them; none with the correction)."""
    ds = simulate(
        paper_spec(robot=robot, gauge=True, encoder_noise=2e-5, touches_per_plane=8, seed=seed)
    )
    calibration = planecal.calibrate(ds.nominal, ds.planes, ds.touches, solver="huber")
    assert calibration.plausibility.passed and calibration.result.ok


def test_a_model_choice_that_could_score_no_fitted_model_is_named_as_the_cause():
    """Every cross-validation refit of the fitted candidates stopped at a low iteration cap, so the
    nominal model was kept and refused as implausible: the refusal names the model choice and the
    cap, not "the model cannot explain these touches" alone (hopfield at its old cap of 10 did
    so)."""
    ds = table_case(21, 0)
    with pytest.raises(ImplausibleResultError) as refused:
        planecal.calibrate(ds.nominal, ds.planes, ds.touches, solver="lm", max_iterations=2)
    message = str(refused.value)
    assert (
        "the model choice kept the nominal model because no fitted model could be scored" in message
    )
    assert (
        "MAP fit of every parameter not scored: max_iterations" in message
        and "raise `max_iterations`" in message
    )
