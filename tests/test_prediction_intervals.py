"""Prediction intervals of a calibration on new touches (``planecal predict --planes``): the
calibrated file's prediction block, the predictive sd against an independent computation, their
coverage on a few seeds, and a moved plane or a missing error told apart."""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest
import yaml
from test_small_data import table_case

import planecal
from planecal import cli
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
    index = [fitted.parameter_names.index(name) for name in free]
    labels = ["X", "Y"]
    normal = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0])}
    tips = planecal.predict(fitted, data.touches.q)
    offset = {k: float(np.mean(tips[data.touches.labels == k] @ normal[k])) for k in labels}

    def design(touches):
        """Residuals and their Jacobian in (free parameters, offset X, offset Y)."""
        n = np.array([normal[k] for k in touches.labels])
        c = np.array([offset[k] for k in touches.labels])
        p = fitted.parameters
        r = residuals(fitted, p, touches.q, n, c)
        J = np.zeros((len(r), len(free) + 2))
        for j, i in enumerate(index):
            step = np.zeros_like(p)
            step[i] = 1e-6 * (1.0 if fitted.is_length[i] else 1e-3)
            J[:, j] = (
                residuals(fitted, p + step, touches.q, n, c)
                - residuals(fitted, p - step, touches.q, n, c)
            ) / (2 * step[i])
        for j, k in enumerate(labels):
            J[:, len(free) + j] = -1.0 * (touches.labels == k)
        return r, J

    r, J = design(data.touches)
    nu = len(r) - J.shape[1]
    sigma2 = float(r @ r) / nu
    C = sigma2 * np.linalg.inv(J.T @ J)
    _, G = design(data.test_touches)
    expected = np.sqrt((np.einsum("mi,ij,mj->m", G, C, G) + sigma2) * nu / (nu - 2))
    assert np.allclose(prediction.sd, expected, rtol=1e-4)
    # the signed distances from the identified planes
    n = np.array([normal[k] for k in data.test_touches.labels])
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
    labels, normal = ["X", "Y"], {"X": np.eye(3)[0], "Y": np.eye(3)[1]}
    tips = planecal.predict(fitted, data.touches.q)
    offset = {k: float(np.mean(tips[data.touches.labels == k] @ normal[k])) for k in labels}

    def design(touches):
        n = np.array([normal[k] for k in touches.labels])
        c = np.array([offset[k] for k in touches.labels])
        p = fitted.parameters
        J = np.zeros((len(touches), len(free) + 2))
        for j, i in enumerate(index):
            step = np.zeros_like(p)
            step[i] = 1e-5 if fitted.is_length[i] else 1e-7
            J[:, j] = (
                residuals(fitted, p + step, touches.q, n, c)
                - residuals(fitted, p - step, touches.q, n, c)
            ) / (2 * step[i])
        for j, k in enumerate(labels):
            J[:, len(free) + j] = -1.0 * (touches.labels == k)
        return residuals(fitted, p, touches.q, n, c), J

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
    }
    for where, damage in damages.items():
        data_ = yaml.safe_load(yaml.safe_dump(good))
        damage(data_["prediction"])
        broken = tmp_path / "broken.yaml"
        broken.write_text(yaml.safe_dump(data_, sort_keys=False))
        with pytest.raises(planecal.InputError) as caught:
            planecal.predict_touches(broken, held, data.planes)
        assert caught.value.field == where, (where, str(caught.value))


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
    data = table_case(25, 2)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    assert np.count_nonzero(calibration.problem.ridge) == 63
    block = yaml.safe_load(calibration.save(tmp_path / "chain.yaml").read_text())["prediction"]
    assert block["effective_unknowns"] < calibration.problem.n_unknowns  # the prior's shrinkage
    if block["noise_dof"] is None:
        assert (
            block["noise_interval_mm"] is None
            and "prior was weighted with" in (block["noise_source"])
        )
        assert block["noise_mm"] == calibration.noise.sigma
    else:
        assert block["noise_dof"] >= 10 and block["noise_dof"] == pytest.approx(
            len(data.touches) - block["effective_unknowns"]
        )
    assert block["planes"]["T"]["fitted"] == ["normal", "offset"]
    held = data.test_touches.subset(np.arange(25))
    from_object = planecal.predict_touches(calibration, held, data.planes)
    from_file = planecal.predict_touches(tmp_path / "chain.yaml", held, data.planes)
    assert np.allclose(from_file.sd, from_object.sd, rtol=1e-4)
    assert np.allclose(from_file.residual, from_object.residual, atol=1e-9)
    # re-registering the table's normal and offset on 25 touches leaves 22 degrees of freedom
    again = planecal.predict_touches(calibration, held, data.planes, reregister=True)
    assert again.planes[0].refitted == "offset and normal" and again.planes[0].misfit_dof == 22


def test_the_re_registration_statistics_match_their_dense_computation():
    """The misfit e' M (M S M)^+ M e and the sd after re-registering (the diagonal of M S M),
    M = I - 11'/m for a plane whose offset is refitted, computed with m x m matrices."""
    data, held = puma(4, shift=0.3)
    calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
    prediction = planecal.predict_touches(calibration, held, data.planes)
    again = planecal.predict_touches(calibration, held, data.planes, reregister=True)
    S = prediction.covariance()
    for check in prediction.planes:
        rows = np.flatnonzero(held.labels == check.label)
        m = len(rows)
        M = np.eye(m) - np.ones((m, m)) / m
        kept = M @ S[np.ix_(rows, rows)] @ M
        e = M @ prediction.residual[rows]
        assert check.misfit == pytest.approx(float(e @ np.linalg.pinv(kept, rcond=1e-10) @ e))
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
