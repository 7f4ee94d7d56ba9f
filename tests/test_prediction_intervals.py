"""Prediction intervals of a calibration on new touches (``planecal predict --planes``): the
calibrated file's prediction block, the predictive sd against an independent computation, their
coverage on a few seeds, and a moved plane or a missing error told apart."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest
import yaml
from test_small_data import calibrated_table_case

import planecal
from planecal import cli
from planecal.calibration.model_choice import HeldOutScale
from planecal.models.data import PlaneSet, PlaneSpec, TouchSet
from planecal.models.simulate import paper_spec, simulate

Z90 = 1.6448536269514722  # |e| <= Z90 sd: the central 90 % interval


def puma(seed: int, shift: float = 0.0):
    """The paper's PUMA with a gauge, encoder noise 5e-5 rad, 20 held-out touches a plane; plane
    X moved by ``shift`` for the held-out touches only (the actual robot and the training
    touches do not depend on it)."""
    spec = paper_spec(gauge=True, encoder_noise=5e-5, test_touches_per_plane=20, seed=seed)
    data = simulate(spec)
    if not shift:
        return data, data.test_touches
    first = spec.planes[0]
    moved = replace(spec, planes=(replace(first, offset=first.offset + shift), *spec.planes[1:]))
    later = simulate(moved)
    assert np.array_equal(later.actual.parameters, data.actual.parameters)
    return data, later.test_touches


def residuals(robot, params, q, normals, offsets):
    tips = planecal.predict(robot.with_parameters(params), q)
    return np.einsum("mc,mc->m", normals, tips) - offsets


PLANAR_NORMALS = {"X": np.eye(3)[0], "Y": np.eye(3)[1]}


def planar_design(calibration, training, steps):
    """For the planar arm touching planes X and Y: the plane offsets fitted to the ``training``
    touches with the calibrated robot, and a function of touches giving their residuals and the
    central-difference Jacobian in (free parameters, offset X, offset Y), with ``steps``
    (length, angle) per parameter."""
    fitted, free = calibration.robot, calibration.problem.free_names
    index = [fitted.parameter_names.index(name) for name in free]
    tips = planecal.predict(fitted, training.q)
    offset = {k: float(np.mean(tips[training.labels == k] @ n)) for k, n in PLANAR_NORMALS.items()}

    def design(touches):
        n = np.array([PLANAR_NORMALS[k] for k in touches.labels])
        c = np.array([offset[k] for k in touches.labels])
        p = fitted.parameters
        J = np.zeros((len(touches), len(free) + 2))
        for j, i in enumerate(index):
            step = np.zeros_like(p)
            step[i] = steps[0] if fitted.is_length[i] else steps[1]
            J[:, j] = (
                residuals(fitted, p + step, touches.q, n, c)
                - residuals(fitted, p - step, touches.q, n, c)
            ) / (2 * step[i])
        for j, k in enumerate(PLANAR_NORMALS):
            J[:, len(free) + j] = -1.0 * (touches.labels == k)
        return residuals(fitted, p, touches.q, n, c), J

    return design, offset


def test_residual_sd_matches_an_independent_least_squares_computation():
    """A planar arm touching two planes of known normal, three parameters free: the sd from
    finite differences of the residuals, sigma^2 = RSS / (N - n), C = sigma^2 (J'J)^-1,
    var = (g'Cg + sigma^2) nu / (nu - 2)."""
    robot = planecal.load_robot("planar3")
    truth = PlaneSet(
        {
            "X": PlaneSpec("X", np.array([1.0, 0.0, 0.0]), 600.0),
            "Y": PlaneSpec("Y", np.array([0.0, 1.0, 0.0]), 500.0),
        }
    )
    data = planecal.simulate(
        robot, truth, touches=10, test_touches=6, errors=(0.0, 0.0), noise=2e-4, seed=5
    )
    free = ["a1", "a2", "theta2"]
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, free=free)
    assert calibration.problem.free_names == free
    prediction = planecal.predict_touches(calibration, data.test_touches, data.planes)

    fitted = calibration.robot
    design, offset = planar_design(calibration, data.touches, (1e-6, 1e-9))

    r, J = design(data.touches)
    nu = len(r) - J.shape[1]
    sigma2 = float(r @ r) / nu
    C = sigma2 * np.linalg.inv(J.T @ J)
    _, G = design(data.test_touches)
    expected = np.sqrt((np.einsum("mi,ij,mj->m", G, C, G) + sigma2) * nu / (nu - 2))
    assert np.allclose(prediction.sd, expected, rtol=1e-4)
    # the signed distances from the identified planes
    n = np.array([PLANAR_NORMALS[k] for k in data.test_touches.labels])
    c = np.array([offset[k] for k in data.test_touches.labels])
    tips = planecal.predict(fitted, data.test_touches.q)
    assert np.allclose(prediction.residual, np.einsum("mc,mc->m", n, tips) - c, atol=1e-9)


@pytest.mark.parametrize("touches", [8, 12])  # 8: too few residual dof, the prior's noise
def test_residual_sd_of_a_map_fit_matches_an_independent_computation(touches):
    """The planar arm under a declared prior and noise s_p: Lambda = s_p^2 / prior scale^2 in
    the robot's units, A = J'J + Lambda, nu = N - tr A^-1 J'J; s the residual's where nu >= 10,
    else s_p (taken as known); C = A^-1 (s_p^2 Lambda + s^2 J'J) A^-1."""
    from planecal.models.priors import PriorScales

    robot = planecal.load_robot("planar3")
    truth = PlaneSet(
        {
            "X": PlaneSpec("X", np.array([1.0, 0.0, 0.0]), 600.0),
            "Y": PlaneSpec("Y", np.array([0.0, 1.0, 0.0]), 500.0),
        }
    )
    data = planecal.simulate(
        robot, truth, touches=touches, test_touches=6, errors=(0.5, 0.005), noise=2e-5, seed=5
    )
    s_p = 0.05
    declared = PriorScales(length=0.5, angle=0.005, tool=1.0)  # declared: not estimated
    calibration = planecal.calibrate(
        data.nominal, data.planes, data.touches, prior=True, noise=s_p, prior_scales=declared
    )
    prediction = planecal.predict_touches(calibration, data.test_touches, data.planes)
    fitted, free = calibration.robot, calibration.problem.free_names
    index = [fitted.parameter_names.index(name) for name in free]
    scale = declared.per_parameter(fitted)[index]
    design, _ = planar_design(calibration, data.touches, (1e-5, 1e-7))

    r, J = design(data.touches)
    G = J.T @ J
    Lam = np.diag(np.concatenate([(s_p / scale) ** 2, [0.0, 0.0]]))
    A_inv = np.linalg.inv(G + Lam)
    nu = len(r) - np.trace(A_inv @ G)
    s, inflation = (np.sqrt(r @ r / nu), nu / (nu - 2)) if nu >= 10 else (s_p, 1.0)
    assert (nu >= 10) == (touches == 12)
    C = A_inv @ (s_p**2 * Lam + s**2 * G) @ A_inv
    _, Gt = design(data.test_touches)
    expected = np.sqrt((np.einsum("mi,ij,mj->m", Gt, C, Gt) + s**2) * inflation)
    assert np.allclose(prediction.sd, expected, rtol=1e-4)


def test_the_saved_file_records_planes_noise_and_covariance_and_predicts_the_same(tmp_path):
    data, held = puma(3)
    calibration = planecal.calibrate(
        data.nominal, data.planes, data.touches, formulation="point-to-plane"
    )
    path = calibration.save(tmp_path / "calibrated.yaml")
    block = yaml.safe_load(path.read_text())["prediction"]
    identified = calibration.problem.planes_at(calibration.result.x)
    assert set(block["planes"]) == {"X", "Y", "Z", "Z2"}
    for label, (normal, offset) in identified.items():
        assert block["planes"][label]["normal"] == [float(v) for v in normal]
        assert block["planes"][label]["offset"] == offset
    low, high = block["noise_interval_mm"]
    assert low < block["noise_mm"] < high
    r = calibration.problem.residual(calibration.result.x)
    rss = float(r @ r)
    # a least-squares fit: the hat matrix's trace is the number of unknowns
    assert block["effective_unknowns"] == pytest.approx(calibration.problem.n_unknowns)
    assert block["noise_dof"] == pytest.approx(len(data.touches) - calibration.problem.n_unknowns)
    assert block["noise_mm"] == pytest.approx(np.sqrt(rss / block["noise_dof"]), rel=1e-9)
    n = len(block["unknowns"])
    assert block["unknowns"] == calibration.problem.unknown_names
    assert len(block["sd"]) == n and [len(row) for row in block["correlation_cholesky"]] == list(
        range(1, n + 1)
    )
    assert np.allclose(planecal.load_robot(path).parameters, calibration.robot.parameters)
    from_object = planecal.predict_touches(calibration, held, data.planes)
    from_file = planecal.predict_touches(path, held, data.planes)
    assert np.allclose(from_file.residual, from_object.residual, atol=1e-9)
    assert np.allclose(from_file.sd, from_object.sd, rtol=1e-4)  # the file's six digits
    assert calibration.to_dict()["prediction"]["noise_mm"] == block["noise_mm"]


def test_coverage_roughly_holds_on_a_few_seeds():
    z, ratio = [], []
    for seed in range(5):
        data, held = puma(seed)
        calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        prediction = planecal.predict_touches(calibration, held, data.planes)
        z.append(prediction.residual / prediction.sd)
        ratio.append(prediction.predicted_rms / prediction.realised_rms)
    z = np.concatenate(z)
    assert 0.82 <= np.mean(np.abs(z) <= Z90) <= 0.96
    assert 0.8 <= np.median(ratio) <= 1.25


def test_a_plane_moved_half_a_millimetre_is_flagged_as_moved_and_unmoved_ones_mostly_not():
    flagged_unmoved, checks, said_moved, said_moved_if_explained = 0, 0, 0, 0
    for seed in range(8):
        data, held = puma(seed, shift=0.5)
        calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        prediction = planecal.predict_touches(calibration, held, data.planes)
        by_label = {check.label: check for check in prediction.planes}
        moved = by_label["X"]
        assert moved.flagged
        assert abs(moved.mean - 0.5) < 3 * moved.mean_sd + 0.05
        line = next(line for line in prediction.summary().split("\n  plane") if line[:3] == " X ")
        said_moved += "the plane moved between sessions" in " ".join(line.split())
        said_moved_if_explained += (moved.misfit_p >= 0.05) == (
            "re-registering its offset explains it" in " ".join(line.split())
        )
        for label in ("Y", "Z", "Z2"):
            flagged_unmoved += by_label[label].flagged
            checks += 1
        again = planecal.predict_touches(calibration, held, data.planes, reregister=True)
        rows = held.labels == "X"
        assert np.sqrt(np.mean(again.residual[rows] ** 2)) < 0.5 * np.sqrt(
            np.mean(prediction.residual[rows] ** 2)
        )
        assert abs(again.residual[rows].mean()) < 1e-9
        assert "re-registered" in again.summary()
    assert flagged_unmoved <= 0.15 * checks  # 5 % expected
    # re-registering the offset explains the shift (the misfit test is approximate: unweighted
    # residuals of touches whose noise varies with the configuration)
    assert said_moved >= 6 and said_moved_if_explained == 8


def test_an_error_the_model_lacks_is_not_taken_for_a_moved_plane():
    """Held-out readings of a joint that sags by 1e-3 rad * cos(q2) (a compliance the model
    lacks): re-registering the planes leaves residuals beyond their sd."""
    beyond = 0
    for seed in range(3):
        data, held = puma(seed)
        calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        q = held.q.copy()
        q[:, 1] += 1e-3 * np.cos(q[:, 1])  # the readings the sagging arm reports
        sagging = TouchSet(held.labels, q, held.source)
        prediction = planecal.predict_touches(calibration, sagging, data.planes, reregister=True)
        beyond += sum(check.misfit_p < 0.05 for check in prediction.planes)
        assert "an error the model lacks" in " ".join(prediction.summary().split())
    assert beyond >= 6  # of 12 planes
    # the same touches without the sag: re-registered, within their sd on most planes
    unsagged = planecal.predict_touches(calibration, held, data.planes, reregister=True)
    assert sum(check.misfit_p >= 0.05 for check in unsagged.planes) >= 3


def test_predict_planes_on_the_command_line(tmp_path, capsys):
    data, held = puma(3, shift=0.5)
    data.write(tmp_path / "data")
    later = replace(data, touches=held)
    later.write(tmp_path / "later")
    d, out = tmp_path / "data", tmp_path / "out.csv"
    calibrated = tmp_path / "calibrated.yaml"
    assert (
        cli.main(
            [
                "calibrate",
                str(d / "robot.yaml"),
                str(d / "touches.csv"),
                "--planes",
                str(d / "planes.yaml"),
                "-o",
                str(calibrated),
            ]
        )
        == 0
    )
    capsys.readouterr()
    command = [
        "predict",
        str(calibrated),
        str(tmp_path / "later" / "touches.csv"),
        "--planes",
        str(d / "planes.yaml"),
    ]
    assert cli.main([*command, "-o", str(out)]) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert f"wrote {len(held)} residuals with their sd (mm) to {out}" in printed
    assert "plane X (20 touches, pose normal given, offset identified)" in printed
    assert "the plane moved between sessions" in printed
    with open(out) as handle:
        rows = list(csv.DictReader(handle))
    library = planecal.predict_touches(calibrated, held, data.planes)
    assert list(rows[0])[-2:] == ["residual_mm", "residual_sd_mm"]
    assert [row["plane"] for row in rows] == held.labels.tolist()
    assert np.allclose([float(row["residual_mm"]) for row in rows], library.residual, atol=1e-6)
    assert np.allclose([float(row["residual_sd_mm"]) for row in rows], library.sd, rtol=1e-9)
    # without -o the CSV is all stdout holds; the summary goes to stderr
    assert cli.main([*command, "--reregister"]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0].endswith("residual_mm,residual_sd_mm")
    assert "planes re-registered on these touches first" in " ".join(captured.err.split())
    assert all(len(line) <= 100 for line in captured.err.splitlines())


def test_predict_planes_refusals_name_the_flag_or_field(tmp_path, capsys):
    data, _ = puma(3)
    paths = data.write(tmp_path / "data")
    robot, touches, planes = (str(paths[k]) for k in ("robot.yaml", "touches.csv", "planes.yaml"))
    assert cli.main(["predict", robot, touches, "--reregister"]) == 2
    assert "field '--reregister'" in capsys.readouterr().err
    assert cli.main(["predict", robot, touches, "--planes", planes]) == 2
    err = capsys.readouterr().err
    assert "field 'prediction': has no prediction block" in err and err.count("\n") == 1
    calibrated = planecal.calibrate(data.nominal, data.planes, data.touches).save(
        tmp_path / "calibrated.yaml"
    )
    assert (
        cli.main(["predict", str(calibrated), str(paths["test_joints.csv"]), "--planes", planes])
        == 2
    )
    err = capsys.readouterr().err
    assert "has no plane column: --planes scores touches of planes" in err
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    other = TouchSet(np.array(["W"] * 3), data.touches.q[:3], "new.csv")
    with pytest.raises(planecal.InputError, match="plane 'W' was not identified"):
        planecal.predict_touches(calibration, other, data.planes)
    given = PlaneSet({"W": PlaneSpec("W", np.array([0.0, 0.0, 1.0]), 10.0)})
    scored = planecal.predict_touches(calibration, other, given)
    assert scored.planes[0].pose == "given" and np.isfinite(scored.sd).all()
    with pytest.raises(planecal.InputError, match="reregister"):
        planecal.predict_touches(calibration, other, given, reregister="yes")


def test_a_damaged_prediction_block_is_refused_naming_its_field(tmp_path):
    data, held = puma(3)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    path = calibration.save(tmp_path / "calibrated.yaml")
    good = yaml.safe_load(path.read_text())
    damages = {
        "prediction.unknowns": lambda b: b["unknowns"].remove(b["unknowns"][-1]),
        "prediction.sd": lambda b: b.__setitem__("sd", b["sd"][:-1]),
        "prediction.correlation_cholesky[1]": lambda b: b["correlation_cholesky"][1].append(0.5),
        "prediction.planes.X.normal": lambda b: b["planes"]["X"].__setitem__("normal", [1, 1, 0]),
        "prediction.planes": lambda b: b.__setitem__("planes", [1, 2]),
        "prediction.effective_unknowns": lambda b: b.__setitem__("effective_unknowns", "lots"),
        "prediction.noise_model": lambda b: b.__setitem__("noise_model", [1, 2]),
        "prediction.noise_model.encoder_rad": lambda b: b.__setitem__(
            "noise_model", {"encoder_rad": "x"}
        ),
        "prediction.noise_model.encoder": lambda b: b.__setitem__("noise_model", {"encoder": 1}),
        "prediction.formulation": lambda b: b.__setitem__("formulation", "aligned-difference"),
    }
    for where, damage in damages.items():
        data_ = yaml.safe_load(yaml.safe_dump(good))
        damage(data_["prediction"])
        broken = tmp_path / "broken.yaml"
        broken.write_text(yaml.safe_dump(data_, sort_keys=False))
        with pytest.raises(planecal.InputError) as caught:
            planecal.predict_touches(broken, held, data.planes)
        assert caught.value.field == where, (where, str(caught.value))
        assert caught.value.file == str(broken), (where, str(caught.value))
    # a weighted fit's block without the noise model its residuals are in
    data_ = yaml.safe_load(yaml.safe_dump(good))
    data_["prediction"]["formulation"] = "weighted-point-to-plane"
    data_["prediction"].pop("noise_model", None)
    broken.write_text(yaml.safe_dump(data_, sort_keys=False))
    with pytest.raises(planecal.InputError, match="needs its noise_model") as caught:
        planecal.predict_touches(broken, held, data.planes)
    assert (caught.value.field, caught.value.file) == ("prediction.noise_model", str(broken))


def test_a_weighted_fit_scales_its_noise_model_and_predicts_from_the_file(tmp_path):
    z = []
    for seed in range(3):
        spec = paper_spec(gauge=True, encoder_noise=5e-5, test_touches_per_plane=20, seed=seed)
        data = simulate(spec)
        calibration = planecal.calibrate(
            data.nominal, data.planes, data.touches, noise_model=spec.noise_model()
        )
        assert calibration.problem.formulation == "weighted-point-to-plane"
        path = calibration.save(tmp_path / f"weighted{seed}.yaml")
        block = yaml.safe_load(path.read_text())["prediction"]
        assert block["noise_model"] == {
            "encoder_rad": 5e-5,
            "retract_step": 0.1,
            "repeatability": 0,
        }
        low, high = block["noise_scale_interval"]
        assert low < block["noise_scale"] < high and low < 1.0 < high  # the model is the truth
        prediction = planecal.predict_touches(path, data.test_touches, data.planes)
        # each touch's noise: the scale times its noise model's sd, which varies with the pose
        assert prediction.noise_sd.std() > 0.05 * prediction.noise_sd.mean()
        z.append(prediction.residual / prediction.sd)
    assert 0.8 <= np.mean(np.abs(np.concatenate(z)) <= Z90) <= 0.97


def test_a_long_chain_under_its_prior_predicts_from_the_file_what_the_object_predicts(tmp_path):
    """A 15-joint chain touching one table 25 times (every parameter under the prior): the
    prior's rows leave few residual degrees of freedom, so the noise is the level the prior was
    weighted with where they are under ten; the file predicts what the calibration does."""
    data, calibration = calibrated_table_case(25, 2)
    assert np.count_nonzero(calibration.problem.ridge) == 63
    block = yaml.safe_load(calibration.save(tmp_path / "chain.yaml").read_text())["prediction"]
    assert block["effective_unknowns"] < calibration.problem.n_unknowns  # the prior's shrinkage
    assert len(data.touches) - block["effective_unknowns"] < 10
    # the level the prior was weighted with, times the factor the held-out touches estimate
    scale = calibration.selection.scale
    assert "prior was weighted with" in block["noise_source"]
    assert "held-out touches estimate" in block["noise_source"]
    assert block["noise_mm"] == pytest.approx(calibration.noise.sigma * np.sqrt(scale.factor))
    assert block["noise_dof"] == pytest.approx(scale.dof) and 2 < scale.dof < scale.n_held
    low, high = block["noise_interval_mm"]
    assert low < block["noise_mm"] < high
    assert block["planes"]["T"]["fitted"] == ["normal", "offset"]
    held = data.test_touches.subset(np.arange(25))
    from_object = planecal.predict_touches(calibration, held, data.planes)
    from_file = planecal.predict_touches(tmp_path / "chain.yaml", held, data.planes)
    assert np.allclose(from_file.sd, from_object.sd, rtol=1e-4)
    assert np.allclose(from_file.residual, from_object.residual, atol=1e-9)
    # re-registering the table's normal and offset on 25 touches leaves 22 degrees of freedom
    again = planecal.predict_touches(calibration, held, data.planes, reregister=True)
    assert again.planes[0].refitted == "offset and normal" and again.planes[0].misfit_dof == 22


def test_a_declared_noise_keeps_its_level_where_the_prior_leaves_few_degrees_of_freedom():
    """The held-out factor rescales only a level the data chose or planecal assumed: a declared
    noise is the user's, and the long chain's prediction keeps it, taken as known."""
    data, _ = calibrated_table_case(25, 2)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches, noise=0.1)
    model = planecal.calibration.prediction.from_calibration(calibration)
    assert calibration.selection.scale is not None and calibration.noise.given
    assert model.noise.sigma == 0.1 and model.noise.dof == np.inf
    assert "held-out" not in model.noise.source


def linear_held_out_map(J, ridge, fold_of):
    """E with E y each row's residual when its fold is held out of the exact refit of the
    linear model (a refit per fold: the residuals are linear in y)."""
    E = np.zeros((len(J), len(J)))
    for fold in np.unique(fold_of):
        out = fold_of == fold
        fit = np.linalg.solve(J[~out].T @ J[~out] + np.diag(ridge), J[~out].T)
        E[np.ix_(out, out)] = np.eye(out.sum())
        E[np.ix_(out, ~out)] = -J[out] @ fit
    return E


@pytest.mark.parametrize("folds", [30, 6])
def test_the_held_out_scale_is_unbiased_with_the_spread_its_degrees_of_freedom_give(folds):
    """A linear Gaussian model of 30 residuals, 12 parameters under a prior of scale s and a
    flat plane offset, drawn 4000 times with the noise and prior both k times what the fit was
    weighted with: the held-out factor's mean is k^2 (the block covariance sigma^2 (I - H)_RR^-1
    of fold R's residuals is exact here) and its variance 2 k^4 / dof (Satterthwaite's dof), for
    leave-one-out and for six folds of five."""
    rng = np.random.default_rng(7)
    n, k, sigma, s, scale = 30, 12, 0.1, 2.0, 1.7
    J = np.hstack([rng.standard_normal((n, k)), np.ones((n, 1))])
    ridge = np.append(np.full(k, sigma**2 / s**2), 0.0)
    fold_of = np.arange(n) % folds
    M = np.eye(n) - J @ np.linalg.solve(J.T @ J + np.diag(ridge), J.T)
    x = np.vstack([scale * s * rng.standard_normal((k, 4000)), rng.uniform(-50, 50, (1, 4000))])
    y = J @ x + scale * sigma * rng.standard_normal((n, 4000))
    held = linear_held_out_map(J, ridge, fold_of) @ y
    found = [HeldOutScale.from_hat(M, e, fold_of, sigma) for e in held.T]
    factors, dof = np.array([f.factor for f in found]), found[0].dof
    assert 2 < dof < n
    assert np.mean(factors) == pytest.approx(scale**2, rel=0.03)
    assert np.var(factors) == pytest.approx(2 * scale**4 / dof, rel=0.12)


def test_the_re_registration_statistics_match_their_dense_computation():
    """The misfit e' M (M S M)^+ M e in the uninflated predictive covariance S, its p-value from
    F(m - 1, nu) (s estimated on nu degrees of freedom), and the sd after re-registering (the
    diagonal of M S M times nu / (nu - 2)), M = I - 11'/m for a plane whose offset is refitted,
    computed with m x m matrices."""
    from scipy import stats

    data, held = puma(4, shift=0.3)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    prediction = planecal.predict_touches(calibration, held, data.planes)
    again = planecal.predict_touches(calibration, held, data.planes, reregister=True)
    nu = yaml.safe_load(yaml.safe_dump(calibration.to_dict()["prediction"]))["noise_dof"]
    assert prediction.inflation == pytest.approx(nu / (nu - 2))
    S = prediction.covariance()
    for check in prediction.planes:
        rows = np.flatnonzero(held.labels == check.label)
        m = len(rows)
        M = np.eye(m) - np.ones((m, m)) / m
        kept = M @ S[np.ix_(rows, rows)] @ M
        e = M @ prediction.residual[rows]
        misfit = float(e @ np.linalg.pinv(kept / prediction.inflation, rcond=1e-10) @ e)
        assert check.misfit == pytest.approx(misfit)
        assert check.misfit_p == pytest.approx(stats.f.sf(misfit / (m - 1), m - 1, nu))
        assert np.allclose(again.sd[rows], np.sqrt(np.diag(kept)), rtol=1e-8)
        assert np.allclose(again.residual[rows], e, atol=1e-9)
        assert check.misfit_dof == m - 1


def test_a_given_offset_replaces_the_identified_one_and_drops_its_uncertainty():
    data, held = puma(3)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    identified = calibration.problem.planes_at(calibration.result.x)
    shifted = dict(data.planes.planes)
    normal, offset = identified["X"]
    shifted["X"] = PlaneSpec("X", normal, offset + 0.2)
    given = planecal.predict_touches(calibration, held, PlaneSet(shifted, data.planes.gauges))
    plain = planecal.predict_touches(calibration, held, data.planes)
    rows = held.labels == "X"
    assert np.allclose(given.residual[rows], plain.residual[rows] - 0.2, atol=1e-9)
    # the offset is taken as exact: its column leaves the gradient, nothing else changes (the
    # identified offset's error, correlated with the robot's, no longer offsets part of it)
    column = calibration.problem.unknown_names.index("offset_X")
    expected = plain.gradient.copy()
    expected[rows, column] = 0.0
    assert np.array_equal(given.gradient, expected)
    C = plain.unknowns_covariance
    variance = (np.einsum("mi,ij,mj->m", expected, C, expected) + plain.noise_sd**2) * (
        plain.inflation
    )
    assert np.allclose(given.sd, np.sqrt(variance)) and not np.allclose(given.sd, plain.sd)
    by_label = {check.label: check for check in given.planes}
    assert by_label["X"].pose == "given" and by_label["Y"].pose == "normal given, offset identified"
    assert any("planes file's offset replace(s) the identified" in note for note in given.notes)


ENCODER_SIGMA = 2e-5  # rad: the scatter of a contact's samples


def sampled_calibration(seed: int, samples: int = 4):
    """The paper cell, noise-free but for encoder noise on every sample: each of its 60 touches a
    plane recorded ``samples`` times (a marker column), calibrated; 40 new single touches a plane
    with the same encoder noise."""
    spec = paper_spec(
        gauge=True, seed=seed, touches_per_plane=60, probe_step=0.0, test_touches_per_plane=40
    )
    data = simulate(spec)
    rng = np.random.default_rng(seed)
    repeat = np.repeat(np.arange(len(data.touches)), samples)
    q = data.touches.q[repeat] + rng.normal(
        0.0, ENCODER_SIGMA, (len(repeat), data.nominal.n_joints)
    )
    markers = np.array([f"c{k}" for k in repeat])
    recorded = TouchSet(data.touches.labels[repeat], q, markers=markers)
    calibration = planecal.calibrate(data.nominal, data.planes, recorded)
    held = data.test_touches
    new = TouchSet(held.labels, held.q + rng.normal(0.0, ENCODER_SIGMA, held.q.shape))
    return data, calibration, new


def test_with_markers_a_new_touch_carries_one_samples_noise_not_a_contacts(tmp_path):
    """The fit sees one touch per contact, the mean of its 4 samples, whose noise is half a
    sample's: a new single touch has a sample's noise, twice the fit's s, and its intervals
    cover at their level."""
    z, ratio = [], []
    for seed in range(3):
        data, calibration, new = sampled_calibration(seed)
        assert calibration.samples is not None and set(calibration.samples.counts) == {4}
        block = yaml.safe_load(calibration.save(tmp_path / f"s{seed}.yaml").read_text())
        block = block["prediction"]
        r = calibration.problem.residual(calibration.result.x)
        contact_s = np.sqrt(float(r @ r) / block["noise_dof"])
        assert block["noise_mm"] == pytest.approx(2.0 * contact_s, rel=1e-9)
        low, high = block["noise_interval_mm"]
        assert low < block["noise_mm"] < high and high < 4.0 * contact_s
        assert "one touch's" in block["noise_source"] and "contact" in block["noise_source"]
        prediction = planecal.predict_touches(calibration, new, data.planes)
        assert np.allclose(prediction.noise_sd, 2.0 * contact_s)
        from_file = planecal.predict_touches(tmp_path / f"s{seed}.yaml", new, data.planes)
        assert np.allclose(from_file.sd, prediction.sd, rtol=1e-4)
        z.append(prediction.residual / prediction.sd)
        ratio.append(prediction.predicted_rms / prediction.realised_rms)
    z = np.concatenate(z)
    assert 0.84 <= np.mean(np.abs(z) <= Z90) <= 0.95  # a contact's noise: about 0.6
    assert 0.85 <= np.median(ratio) <= 1.2


def test_repeated_or_collinear_touches_re_register_the_offset_only():
    """A table whose normal was identified, re-touched at one point five times or at two points
    (on a line): neither fixes a normal, so re-registration fits the offset alone, on m - 1
    degrees of freedom, and the misfit is a finite number >= 0 with a p-value; one touch leaves
    none, which the summary says it cannot judge."""
    data, calibration = calibrated_table_case(25, 2)
    held = data.test_touches
    cases = {"repeat one point": [3] * 5, "lie on one line": [3, 3, 7, 7, 7, 3]}
    for said, index in cases.items():
        touches = TouchSet(held.labels[index], held.q[index])
        for reregister in (False, True):
            prediction = planecal.predict_touches(
                calibration, touches, data.planes, reregister=reregister
            )
            (check,) = prediction.planes
            assert check.refitted == "offset" and check.misfit_dof == len(index) - 1
            assert check.misfit >= 0 and 0 <= check.misfit_p <= 1
            assert any(said in note and "offset only" in note for note in prediction.notes)
            if reregister:  # the offset moved by the mean residual, nothing tilted
                rows = prediction.residual
                assert abs(rows.mean()) < 1e-9
    # three distinct points span the table: its normal is re-registered too
    spread = planecal.predict_touches(
        calibration, held.subset(np.arange(5)), data.planes, reregister=True
    )
    assert spread.planes[0].refitted == "offset and normal" and spread.planes[0].misfit_dof == 2
    assert not spread.notes
    one = planecal.predict_touches(calibration, held.subset([0]), data.planes, reregister=True)
    assert one.planes[0].misfit_p is None
    text = " ".join(one.summary().split())
    assert (
        "cannot judge the fit (re-registering its offset on 1 touch(es) leaves no degrees" in text
    )
    assert "within their sd" not in text and "beyond their sd" not in text


def test_the_misfit_test_holds_its_level_with_the_noise_estimated_on_few_degrees_of_freedom():
    """Gaussian residuals of covariance sigma^2 (diag(v) + B B') shifted by a move of the plane,
    the level sigma^2 estimated on nu = 6 degrees of freedom: p < 0.05 on about 5 % of draws (the
    misfit in the estimated, uninflated covariance is (m - 1) F(m - 1, nu)); chi-square on the
    same misfit rejects about a quarter of them, chi-square on the misfit in the inflated
    covariance about an eighth."""
    from scipy.special import chdtrc

    from planecal.calibration.prediction import _misfit_p, _reregistration

    rng = np.random.default_rng(11)
    m, nu, sigma, draws = 12, 6, 0.02, 4000
    v = rng.uniform(0.5, 2.0, m)
    B = 0.3 * rng.normal(size=(m, 3))
    root = np.linalg.cholesky(np.diag(v) + B @ B.T)
    H = -np.ones((m, 1))
    rejected = chi_square_rejected = inflated_rejected = 0
    for _ in range(draws):
        e = sigma * root @ rng.normal(size=m) + rng.normal(0.0, 1.0)  # any move of the plane
        s2 = sigma**2 * rng.chisquare(nu) / nu
        _, misfit, dof = _reregistration(np.sqrt(s2) * B, s2 * v, nu / (nu - 2), H, e)
        p, why = _misfit_p(misfit, dof, float(nu), m, False)
        assert dof == m - 1 and not why
        rejected += p < 0.05
        chi_square_rejected += _misfit_p(misfit, dof, np.inf, m, False)[0] < 0.05
        inflated_rejected += chdtrc(dof, misfit * (nu - 2) / nu) < 0.05
    assert 0.04 <= rejected / draws <= 0.06
    assert chi_square_rejected / draws > 0.2 and inflated_rejected / draws > 0.1


def test_the_noise_on_two_or_fewer_degrees_of_freedom_gives_no_interval_and_no_verdict(tmp_path):
    data, held = puma(3, shift=0.5)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    path = calibration.save(tmp_path / "calibrated.yaml")
    node = yaml.safe_load(path.read_text())
    node["prediction"]["noise_dof"] = 2.0  # a fit that left two degrees of freedom
    path.write_text(yaml.safe_dump(node, sort_keys=False))
    for reregister in (False, True):
        prediction = planecal.predict_touches(path, held, data.planes, reregister=reregister)
        assert np.isinf(prediction.inflation)
        assert all(not c.flagged and c.misfit_p is None for c in prediction.planes)
        text = " ".join(prediction.summary().split())
        assert "no interval exists: the noise is estimated on 2 degrees of freedom" in text
        assert text.count("cannot judge (no interval)") == 4
        for verdict in ("within", "beyond", "differs from 0", "moved", "sd inf"):
            assert verdict not in text, verdict


def test_no_touches_to_predict_is_refused():
    data, _ = puma(3)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    empty = TouchSet(np.array([], dtype=str), np.zeros((0, data.nominal.n_joints)))
    with pytest.raises(planecal.InputError, match="no touches to predict") as caught:
        planecal.predict_touches(calibration, empty, data.planes)
    assert caught.value.field == "touches"


def test_predict_planes_names_the_line_of_an_empty_or_unknown_plane_label(tmp_path, capsys):
    data, held = puma(3)
    calibrated = planecal.calibrate(data.nominal, data.planes, data.touches).save(
        tmp_path / "calibrated.yaml"
    )
    paths = data.write(tmp_path / "data")
    source = paths["touches.csv"].read_text().splitlines()
    header, rows = source[0], source[1:]  # the header on line 1, touch k on line k + 2
    for label, k, said in (("", 6, "empty plane label"), ("W", 9, "plane 'W' was not identified")):
        changed = list(rows)
        changed[k] = label + changed[k][changed[k].index(",") :]
        for j in (k + 3, k + 5):  # more touches of it: the first one is named
            changed[j] = label + changed[j][changed[j].index(",") :]
        touches = tmp_path / "touches.csv"
        touches.write_text("\n".join([header, *changed]) + "\n")
        command = ["predict", str(calibrated), str(touches), "--planes", str(paths["planes.yaml"])]
        assert cli.main(command) == 2
        err = capsys.readouterr().err
        assert f"{touches}:{k + 2}, field 'plane': {said}" in err, err


def test_a_calibration_written_although_implausible_says_so_in_the_prediction(tmp_path):
    data, held = puma(4)
    calibration = planecal.calibrate(
        data.nominal, data.planes, data.touches, noise=1e-4, accept_implausible=True
    )
    assert not calibration.plausibility.passed  # 0.1 um declared: the residual is above it
    path = calibration.save(tmp_path / "implausible.yaml")
    for source in (calibration, path):
        text = planecal.predict_touches(source, held, data.planes).summary()
        assert "failed the plausibility gate" in text and "residual" in text, text
    sound = planecal.calibrate(data.nominal, data.planes, data.touches)
    assert "plausibility" not in planecal.predict_touches(sound, held, data.planes).summary()
