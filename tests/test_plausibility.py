"""The plausibility gate and the diagnosis of ``planecal calibrate`` on a user's typical mistakes:
each ends with a non-zero exit, no output file and a one-line message naming the culprit, while the
same data done right calibrates (simulated PUMA with a gauge, and the UR5; in-process CLI calls)."""

from __future__ import annotations

import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from planecal import cli
from planecal.calibration.causes import compared
from planecal.calibration.flow import check_nominal
from planecal.calibration.gate import check_geometry, sigmas_limit
from planecal.models.data import TouchSet, save_touches
from planecal.models.errors import InputError
from planecal.models.formatting import format_number
from planecal.models.kinematics import forward_kinematics, make_robot
from planecal.models.robots import load_robot, save_robot
from planecal.models.simulate import SimulatedPlane, paper_spec, simulate

ENCODER_NOISE = 1e-5  # rad


@pytest.fixture(scope="module")
def puma(tmp_path_factory):
    ds = simulate(paper_spec(gauge=True, encoder_noise=ENCODER_NOISE, touches_per_plane=20, seed=4))
    return ds, ds.write(tmp_path_factory.mktemp("puma"))


@pytest.fixture(scope="module")
def puma_known_offset(tmp_path_factory):
    """The floor plane Z at a known offset of -300 mm (no gauge: the offset fixes the scale)."""
    spec = paper_spec(encoder_noise=ENCODER_NOISE, touches_per_plane=20, seed=5)
    planes = spec.planes[:2] + (SimulatedPlane("Z", (0.0, 0.0, 1.0), -300.0, offset_known=True),)
    ds = simulate(replace(spec, planes=planes))
    return ds, ds.write(tmp_path_factory.mktemp("offset"))


@pytest.fixture(scope="module")
def ur5(tmp_path_factory):
    ds = simulate(
        paper_spec(
            robot="ur5", gauge=True, encoder_noise=ENCODER_NOISE, touches_per_plane=20, seed=6
        )
    )
    return ds, ds.write(tmp_path_factory.mktemp("ur5"))


def calibrate(case, tmp_path, capsys, edit=None, extra=()):
    """Copy the case's files into a fresh folder, apply ``edit(folder)``, run calibrate; (exit code,
    stdout, stderr, output path)."""
    _, paths = case
    tmp_path = Path(tmp_path) / f"run{len(list(Path(tmp_path).iterdir()))}"
    tmp_path.mkdir()
    for name in ("robot.yaml", "planes.yaml", "touches.csv"):
        shutil.copy(paths[name], tmp_path / name)
    if edit:
        edit(tmp_path)
    out = tmp_path / "out.yaml"
    code = cli.main(
        [
            "calibrate",
            str(tmp_path / "robot.yaml"),
            str(tmp_path / "touches.csv"),
            "--planes",
            str(tmp_path / "planes.yaml"),
            "-o",
            str(out),
            *extra,
        ]
    )
    captured = capsys.readouterr()
    return code, captured.out, captured.err, out


def measured(pattern: str, err: str) -> float:
    return float(re.search(pattern, err).group(1))


def refused(code, err, out: Path, *expected):
    assert code != 0 and not out.exists()
    assert (
        err.count("\n") == 1
        and err.startswith("planecal calibrate: error: ")
        and "Traceback" not in err
    ), err
    for text in expected:
        assert text in err, (text, err)


def set_yaml(name: str, change):
    def edit(folder: Path):
        data = yaml.safe_load((folder / name).read_text())
        change(data)
        (folder / name).write_text(yaml.safe_dump(data, sort_keys=False))

    return edit


def set_gauge(distance: float):
    return set_yaml("planes.yaml", lambda data: data["gauges"][0].update(distance=distance))


def set_touches(change):
    def edit(folder: Path):
        lines = (folder / "touches.csv").read_text().splitlines()
        rows = [line.split(",") for line in lines[1:]]
        change(rows)
        (folder / "touches.csv").write_text(
            "\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n"
        )

    return edit


def swap_q2_q3(rows):
    for row in rows:  # plane, q1, q2, q3, ...
        row[2], row[3] = row[3], row[2]


def one_configuration(rows):
    for row in rows:
        row[1:] = rows[0][1:]


def one_point_on_x(rows):
    first = next(r for r in rows if r[0] == "X")
    for row in rows:
        if row[0] == "X":
            row[1:] = first[1:]


@pytest.mark.parametrize("case", ["puma", "ur5"])
def test_the_controls_calibrate_and_say_they_are_plausible(case, request, tmp_path, capsys):
    code, out, _, written = calibrate(request.getfixturevalue(case), tmp_path, capsys)
    assert code == 0 and written.exists()
    assert "plausible: identified errors within" in out
    # no default noise: the touches' own, with its degrees of freedom, which cannot judge the
    # residual it is estimated from, and the summary says so
    assert re.search(
        r"residual RMS [0-9.]+ mm \(not judged: the [0-9.]+ mm touch noise is estimated from it, "
        r"estimated [^,]*, [0-9.]+ degrees of freedom",
        " ".join(out.split()),
    )
    assert "plausibility" not in yaml.safe_load(written.read_text())


def swap_plane_labels(count: int):
    """The first ``count`` touches of plane X labelled Y."""

    def change(rows):
        for row in [r for r in rows if r[0] == "X"][:count]:
            row[0] = "Y"

    return set_touches(change)


def test_normal_consistency_is_judged_on_the_planes_it_fits(puma, tmp_path, capsys):
    """normal-consistency uses no plane pose, so it cannot see the base's rotation about z or the
    scale the planes file fixes: the gate judges the touches' coplanarity, not the file's normals
    (against which the sound fit was refused, the diagnosis blaming a correct normal)."""
    code, out, err, written = calibrate(
        puma, tmp_path, capsys, extra=["--formulation", "normal-consistency"]
    )
    assert code == 0 and written.exists(), err
    assert "plausible: identified errors within" in out
    code, _, err, written = calibrate(
        puma, tmp_path, capsys, swap_plane_labels(8), ["--formulation", "normal-consistency"]
    )
    refused(code, err, written, "implausible result")


def test_negated_gauge_is_a_mirrored_robot_named_by_the_gauge(puma, tmp_path, capsys):
    code, _, err, out = calibrate(puma, tmp_path, capsys, set_gauge(-200.0))
    refused(
        code,
        err,
        out,
        "mirrored",
        "gauge Z-Z2 measures the distance +",
        "where the file says -200",
        "opposite sign",
        "gauges[0].distance",
    )
    assert measured(r"measures the distance ([+-][\d.]+)", err) == pytest.approx(200.0, rel=0.01)


def test_gauge_ten_times_too_large_grows_the_robot(puma, tmp_path, capsys):
    code, _, err, out = calibrate(puma, tmp_path, capsys, set_gauge(2000.0))
    refused(
        code, err, out, "grew to", "gauge Z-Z2 measures the distance +", "10 times the measured"
    )
    assert measured(r"grew to ([\d.]+) times", err) == pytest.approx(10.0, rel=0.01)
    assert measured(r"measures the distance ([+-][\d.]+)", err) == pytest.approx(200.0, rel=0.01)


def test_gauge_distance_zero_is_refused_when_loading(puma, tmp_path, capsys):
    code, _, err, out = calibrate(puma, tmp_path, capsys, set_gauge(0))
    refused(code, err, out, "planes.yaml", "gauges[0].distance", "one plane")


def test_known_offset_in_metres_is_named_with_its_measured_value(
    puma_known_offset, tmp_path, capsys
):
    code, out_text, _, written = calibrate(puma_known_offset, tmp_path, capsys)
    assert code == 0 and written.exists(), out_text  # the control: -300 mm as measured
    edit = set_yaml("planes.yaml", lambda data: data["planes"]["Z"].update(offset=-0.3))
    code, _, err, out = calibrate(puma_known_offset, tmp_path, capsys, edit)
    refused(
        code,
        err,
        out,
        "d1 moved ",
        "plane Z's known offset puts it at -",
        "file says -0.3",
        "1/1000 of the measured: metres",
        "planes.Z.offset",
    )
    assert measured(r"d1 moved ([\d.]+) mm", err) == pytest.approx(300.0, rel=0.01)
    assert measured(r"puts it at (-[\d.]+)", err) == pytest.approx(-300.0, rel=0.01)


@pytest.mark.parametrize(
    "a2, expected",
    [
        (1.5e153, ["field 'links[1].a'", "1.5e+153"]),  # the loader's bound
        (2.5e5, ["field 'a2'", "2.500e+05 mm is beyond", "typo or a wrong unit"]),
    ],
)
def test_absurd_nominal_length_is_refused(a2, expected, puma, tmp_path, capsys):
    code, _, err, out = calibrate(
        puma, tmp_path, capsys, set_yaml("robot.yaml", lambda d: d["links"][1].update(a=a2))
    )
    refused(code, err, out, *expected)


@pytest.mark.parametrize("case", ["puma", "ur5"])
def test_degrees_fed_to_a_radian_robot_file_are_named(case, request, tmp_path, capsys):
    ds, _ = request.getfixturevalue(case)

    def radian_robot(folder):
        save_robot(
            replace(load_robot(folder / "robot.yaml"), angle_unit="rad"), folder / "robot.yaml"
        )
        save_touches(ds.touches, folder / "touches.csv", angle_unit="deg")

    code, _, err, out = calibrate(request.getfixturevalue(case), tmp_path, capsys, radian_robot)
    refused(
        code,
        err,
        out,
        "exceed a full turn",
        "angle_unit is rad",
        "look like degrees",
        "angle_unit: deg",
    )


def test_one_configuration_for_every_touch_is_refused(puma, tmp_path, capsys):
    code, _, err, out = calibrate(puma, tmp_path, capsys, set_touches(one_configuration))
    refused(code, err, out, "all 80 touches repeat one joint configuration")


def test_all_touches_of_a_plane_identical_name_the_plane(puma, tmp_path, capsys):
    code, _, err, out = calibrate(puma, tmp_path, capsys, set_touches(one_point_on_x))
    refused(
        code,
        err,
        out,
        "the 20 touches of plane X are one point",
        "without the 20 touches of plane X",
    )


def test_accept_implausible_writes_the_result_marked(puma, tmp_path, capsys):
    code, out, _, written = calibrate(
        puma, tmp_path, capsys, set_gauge(-200.0), ["--accept-implausible"]
    )
    assert (
        code == 0 and "IMPLAUSIBLE, kept with --accept-implausible: " in out and "mirrored" in out
    )
    note = yaml.safe_load(written.read_text())["plausibility"]
    assert note["status"].startswith("implausible") and any(
        "mirrored" in line for line in note["failed"]
    )
    mirrored = load_robot(written)  # a marked file still loads
    assert mirrored.a[1] < 0 < puma[0].nominal.a[1]


def test_prior_scales_from_the_robot_file_and_the_flags(puma, tmp_path, capsys):
    tight = set_yaml("robot.yaml", lambda d: d.update(prior={"length": 0.01}))
    code, _, err, out = calibrate(puma, tmp_path, capsys, tight)
    refused(code, err, out, "standard deviations (prior 0.01 mm")
    code, _, err, out = calibrate(puma, tmp_path, capsys, extra=["--prior-length", "0.01"])
    refused(code, err, out, "standard deviations (prior 0.01 mm")
    code, _, _, written = calibrate(puma, tmp_path, capsys, tight, ["--prior-length", "2"])
    assert code == 0 and yaml.safe_load(written.read_text())["prior"] == {"length": 0.01}
    code, _, err, out = calibrate(puma, tmp_path, capsys, extra=["--prior-angle", "-1"])
    refused(code, err, out, "--prior-angle", "must be > 0")


def test_declared_noise_is_what_the_residual_is_judged_against(puma, tmp_path, capsys):
    code, _, err, out = calibrate(puma, tmp_path, capsys, extra=["--noise", "0.001"])
    refused(code, err, out, "above the 0.001 mm touch noise (declared with --noise")


def test_iteration_cap_names_the_option_that_raises_it(puma, tmp_path, capsys):
    # the minimal set itself: for data this small the default may fall back to the nominal model
    code, _, err, out = calibrate(
        puma, tmp_path, capsys, extra=["--max-iterations", "1", "--free", "identifiable"]
    )
    refused(code, err, out, "ended max_iterations", "iteration cap (1)", "--max-iterations")
    code, _, err, out = calibrate(puma, tmp_path, capsys, extra=["--max-iterations", "0"])
    refused(code, err, out, "--max-iterations")


def test_a_length_unit_without_prior_scales_is_refused(puma, tmp_path, capsys):
    code, _, err, out = calibrate(
        puma, tmp_path, capsys, set_yaml("robot.yaml", lambda d: d.update(length_unit="cm"))
    )
    refused(code, err, out, "length_unit", "cm")


def test_a_length_far_above_the_others_is_refused():
    links = [{"a": a, "d": 0.0, "alpha": 0.0} for a in (10.0, 10.0, 5000.0)]
    with pytest.raises(InputError, match="a3.*250 times the sum of the robot's other lengths"):
        check_nominal(make_robot("arm", "dh", links), file="arm.yaml")
    check_nominal(make_robot("arm", "dh", links[:2]))
    with pytest.raises(InputError, match="field 'length_unit': must be one of mm, m, got 'cm'"):
        check_nominal(make_robot("arm", "dh", links[:2], length_unit="cm"))


def test_unit_comparisons_and_thresholds():
    assert compared(-200.0, 200.9, "mm") == "the measured value with the opposite sign"
    assert compared(2000.0, 200.9, "mm").startswith("10 times the measured")
    assert compared(-0.3, -300.2, "mm").endswith("metres instead of mm?")
    assert compared(150.0, 200.0, "mm") == "0.75 times the measured"
    assert sigmas_limit(1) == pytest.approx(3.2905, abs=1e-4)
    assert sigmas_limit(1) < sigmas_limit(20) < sigmas_limit(120000)
    assert np.isfinite(sigmas_limit(0))


@pytest.fixture(scope="module")
def ur5_noisy(tmp_path_factory):
    """Encoder noise of 5e-4 rad, a real cell's: touches scatter ~0.3 mm, above the 0.1 mm
    default."""
    ds = simulate(
        paper_spec(robot="ur5", gauge=True, encoder_noise=5e-4, touches_per_plane=12, seed=7)
    )
    return ds, ds.write(tmp_path_factory.mktemp("ur5_noisy"))


def test_noise_above_the_default_is_estimated_from_the_data_not_refused(
    ur5_noisy, tmp_path, capsys
):
    """Touches scattering three times planecal's default noise for a touch probe: with data
    enough to estimate it, the estimate judges the residual, not the default (which refused
    them), and the summary shows it; declared, too small a noise still refuses them."""
    ds, _ = ur5_noisy
    code, out, err, written = calibrate(ur5_noisy, tmp_path, capsys)
    assert code == 0 and written.exists(), err
    shown = re.search(
        r"not judged: the ([0-9.]+) mm touch noise is estimated from it, estimated [^,]*, "
        r"([0-9.]+) degrees of freedom",
        " ".join(out.split()),
    )
    assert shown, out
    # the touches' realised scatter about the true planes with the actual robot
    tips = forward_kinematics(ds.actual, ds.touches.readings)
    true = np.array([ds.true_planes[label] for label in ds.touches.labels], dtype=object)
    normals = np.stack([n for n, _ in true]).astype(float)
    offsets = np.array([c for _, c in true], dtype=float)
    realised = float(np.sqrt(np.mean((np.sum(normals * tips, axis=1) - offsets) ** 2)))
    assert realised > 0.2  # the default 0.1 mm is far below it
    assert 0.5 * realised < float(shown.group(1)) < 2.0 * realised
    code, _, err, out = calibrate(ur5_noisy, tmp_path, capsys, extra=["--noise", "0.1"])
    refused(code, err, out, "touch noise (declared with --noise")


def test_a_declared_noise_model_judges_the_weighted_residuals(ur5_noisy, tmp_path, capsys):
    """The weighted fit's residuals are in units of each touch's predicted sigma: the true encoder
    noise passes, one 100 times too small is refused as understating the noise."""
    unit = load_robot(ur5_noisy[1]["robot.yaml"]).angle_unit
    sigma = 5e-4 if unit == "rad" else float(np.degrees(5e-4))
    code, _, err, written = calibrate(
        ur5_noisy, tmp_path, capsys, extra=["--encoder-noise", str(sigma)]
    )
    assert code == 0 and written.exists(), err
    code, _, err, out = calibrate(
        ur5_noisy, tmp_path, capsys, extra=["--encoder-noise", str(sigma / 100)]
    )
    refused(code, err, out, "noise model understates the touch noise")


def test_a_refit_that_fails_leaves_the_fits_own_kept_touches_judged():
    """Where the refit without outliers does not converge, the fit's own residuals of its kept
    touches are judged, each beside its own touch's plane: the worst plane is named (this path
    had indexed the kept residuals with every touch's labels)."""
    from types import SimpleNamespace

    from planecal.calibration.gate import check_result
    from planecal.models.build import build_problem
    from planecal.models.priors import PriorScales
    from planecal.solvers import get_solver

    ds = simulate(
        paper_spec(
            gauge=True,
            encoder_noise=ENCODER_NOISE,
            touches_per_plane=20,
            seed=7,
            false_trigger_rate=0.1,
        )
    )
    problem = build_problem(ds.nominal, ds.planes, ds.touches)
    result = get_solver("lm").solve(problem)
    failing = SimpleNamespace(solve=lambda sub: SimpleNamespace(ok=False))
    verdict = check_result(problem, result, PriorScales(), 1e-6, failing)  # a noise no fit meets
    residual = next(f.text for f in verdict.findings if f.kind == "residual")
    assert verdict.outliers > 0 and re.search(r"worst on plane (X|Y|Z|Z2) ", residual), residual


def test_degrees_declared_as_radians_in_the_touches_file_are_named(ur5, tmp_path, capsys):
    """A degree robot whose touches file says `# angle_unit: rad` above degree readings."""

    def radian_comment(folder: Path):
        path = folder / "touches.csv"
        path.write_text("# angle_unit: rad\n" + path.read_text())

    code, _, err, out = calibrate(ur5, tmp_path, capsys, radian_comment)
    refused(
        code,
        err,
        out,
        "exceed a full turn read as radians",
        "`# angle_unit:` line says",
        "robot file's angle_unit is deg",
        "correct or remove the `# angle_unit:` line",
    )


def test_a_collapse_is_blamed_on_the_scale_only_where_nothing_holds_it():
    """With --free auto or identifiable a scale reference is held, so a collapse means touches no
    one robot explains (it was blamed on the missing gauge, advising the default already in use)."""
    from planecal.calibration.causes import scale_reference
    from planecal.models.problem import Problem
    from planecal.solvers import Status, get_solver

    ds = simulate(paper_spec(seed=1, touches_per_plane=8))
    problem = Problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", [], None, None)
    collapsed = replace(get_solver("lm").solve(problem), status=Status.COLLAPSED)
    for free in ("auto", "identifiable"):
        cause = str(scale_reference(ds.planes, "point-to-plane", collapsed, free))
        assert "scale is fixed" in cause and "plane labels and false triggers" in cause, cause
    assert "no gauge and no known offset" in str(
        scale_reference(ds.planes, "point-to-plane", collapsed, "all")
    )
    assert "uses no gauge" in str(
        scale_reference(ds.planes, "normal-consistency", collapsed, ["a2", "d3"])
    )
    assert (
        scale_reference(
            ds.planes, "point-to-plane", replace(collapsed, status=Status.CONVERGED), "all"
        )
        is None
    )


def test_joint_columns_in_another_order_are_named(puma, tmp_path, capsys):
    """The recorder wrote q2 and q3 in each other's place: the diagnosis undoes each common joint
    convention slip (sign, order, a quarter-turn zero) that the nominal robot's coplanarity favours,
    and names the one whose refit passes the gate."""

    def exchange(rows):
        for row in rows:
            row[2], row[3] = row[3], row[2]

    code, _, err, out = calibrate(puma, tmp_path, capsys, set_touches(exchange))
    refused(
        code,
        err,
        out,
        "with columns q2 and q3 exchanged the touches calibrate plausibly",
        "swap columns q2 and q3 of",
    )


def test_a_weighted_fit_whose_outliers_take_a_whole_plane_is_refused_in_one_line(tmp_path, capsys):
    """The gate's refit without outliers can drop every touch of a plane, which lays its unknowns
    out differently; a weighted fit's re-flagging read the refit's x in the full layout (an
    IndexError and a traceback, on a gauge in metres with a noise model that understates the
    retract steps)."""
    ds = simulate(
        paper_spec(robot="ur5", gauge=True, encoder_noise=2e-5, touches_per_plane=12, seed=22)
    )
    case = ds, ds.write(tmp_path / "data")
    code, _, err, out = calibrate(
        case, tmp_path, capsys, set_gauge(0.2), extra=("--encoder-noise", "2e-5")
    )
    refused(code, err, out, "weighted residual RMS", "the noise model understates the touch noise")


def test_a_slip_in_the_data_is_named_rather_than_the_model_choice_it_stopped(tmp_path, capsys):
    """Swapped joint columns also stop the small-data model choice's refits (at the iteration cap):
    the refusal names the swap, not the model choice and a higher cap."""
    ds = simulate(
        paper_spec(robot="ur5", gauge=True, encoder_noise=2e-5, touches_per_plane=12, seed=22)
    )
    case = ds, ds.write(tmp_path / "data")
    code, _, err, out = calibrate(
        case,
        tmp_path,
        capsys,
        set_touches(swap_q2_q3),
        extra=("--encoder-noise", "2e-5", "--probe-step", "0.1"),
    )
    refused(code, err, out, "with columns q2 and q3 exchanged the touches calibrate plausibly")
    assert "the model choice kept the nominal model" not in err


def test_geometry_spreads_are_the_readings_own():
    """check_geometry's spreads, from per-plane sums about each plane's first touch, are reach x
    the RMS spread of the readings computed directly, per plane and over every touch; a plane
    whose touches all repeat one configuration away from the first touch's spreads exactly 0."""
    robot = load_robot("puma560-paper")
    rng = np.random.default_rng(5)
    labels = np.array(["Y"] * 25 + ["X"] * 15 + ["Z"] * 20)
    centres = {label: rng.uniform(-3.0, 3.0, 6) for label in "XYZ"}
    q = np.array([centres[label] for label in labels]) + 0.01 * rng.standard_normal((60, 6))
    q[40:] = q[45]  # plane Z: twenty copies of one configuration
    touches = TouchSet(labels, q)
    found = {f.subject: f.text for f in check_geometry(robot, touches, noise=1e9)}
    every = robot.reach * np.sqrt(q.var(axis=0).sum())
    assert f"at most {format_number(every)} mm" in found["touches"]
    one = {f.subject: f.text for f in check_geometry(robot, touches, noise=every / 10)}
    assert list(one) == ["plane X", "plane Y", "plane Z"]
    for label in "XY":
        spread = robot.reach * np.sqrt(q[labels == label].var(axis=0).sum())
        assert f"(spread at most {format_number(spread)} mm)" in one[f"plane {label}"]
    assert "(spread at most 0 mm)" in one["plane Z"]  # np.var's rounding gives 1e-12 mm
