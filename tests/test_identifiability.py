"""Identifiability analysis: the paper setup's known null directions and the scale gauge."""

import json

from planecal.cli import main
from planecal.models.build import build_problem
from planecal.models.identifiability import analyze

PAPER_NULLS = ["d1", "d3 - d2", "alpha6"]
SCALE = "length scale (all lengths and unknown plane offsets in proportion)"


def report(ds, formulation, planes=None):
    return analyze(
        build_problem(ds.nominal, planes or ds.planes, ds.touches, formulation, free="all")
    )


def test_paper_setup_names_d1_the_d2_d3_split_alpha6_and_the_scale(paper_data):
    rep = report(paper_data, "aligned-difference")
    assert (rep.n_residuals, rep.n_unknowns) == (117, 24)
    assert rep.rank == 20
    assert rep.unidentifiable == PAPER_NULLS + [SCALE]
    assert rep.scale_observable is False
    assert len(rep.minimal_set) == 20 and {"d1", "alpha6"} <= set(rep.fixed)
    assert rep.condition_number > 1 and rep.observability["O1"] > 0


def test_a_gauge_makes_the_scale_observable(paper_data_gauge):
    for formulation in ("aligned-difference", "point-to-plane"):
        rep = report(paper_data_gauge, formulation)
        assert rep.scale_observable is True, formulation
        assert SCALE not in rep.unidentifiable
    rep = report(paper_data_gauge, "point-to-plane")
    assert rep.unidentifiable == ["d1 + Z offset", "d3 - d2", "alpha6"]
    assert rep.rank == rep.n_unknowns - 3


def test_normal_consistency_cannot_see_a_base_rotation(paper_data_gauge):
    """Without plane poses even a gauge does not fix the scale, and rotating the base about z
    keeps every plane a plane."""
    rep = report(paper_data_gauge, "normal-consistency")
    assert rep.scale_observable is False
    assert "base rotation about z (theta1)" in rep.unidentifiable and "theta1" in rep.fixed


def test_known_offset_fixes_the_scale(paper_data):
    from planecal.models.data import PlaneSet, PlaneSpec

    planes = dict(paper_data.planes.planes)
    normal, offset = paper_data.true_planes["X"]
    planes["X"] = PlaneSpec("X", normal, offset)
    rep = report(paper_data, "point-to-plane", PlaneSet(planes, []))
    assert rep.scale_observable is True


def test_command_line_json(paper_data, tmp_path, capsys):
    paths = paper_data.write(tmp_path)
    code = main(
        [
            "identifiability",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            "--formulation",
            "aligned-difference",
            "--json",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert (
        data["parameters"][:4] == ["a1", "d1", "alpha1", "theta1"] and len(data["parameters"]) == 24
    )
    assert data["rank"] == 20 and isinstance(data["condition_number"], float)
    assert "d3 - d2" in data["unidentifiable"] and data["scale_observable"] is False
    main(
        [
            "identifiability",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
        ]
    )
    text = capsys.readouterr().out
    assert "NOT observable" in text and "d3 - d2" in text


def test_command_line_json_counts_the_robot_block_and_names_weak_directions(
    paper_data_gauge, tmp_path, capsys
):
    from planecal.models.build import build_problem as build
    from planecal.models.robots import save_robot
    from planecal.solvers import get_solver

    ds = paper_data_gauge
    paths = ds.write(tmp_path)
    # a robot calibrated in plain DH: axes 2 and 3 slightly
    # non-parallel, d3 - d2 no longer exactly null
    save_robot(
        get_solver("lm").solve(build(ds.nominal, ds.planes, ds.touches)).robot,
        tmp_path / "calibrated.yaml",
    )
    code = main(
        [
            "identifiability",
            str(tmp_path / "calibrated.yaml"),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
            "--noise",
            "0.1",
            "--json",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["n_parameters"], data["n_plane_unknowns"]) == (24, data["n_unknowns"] - 24)
    assert data["parameter_rank"] == 22 and data["rank"] == data["n_unknowns"] - 2
    assert list(data["robot_observability"]) == ["O1", "O2", "O3", "O4 (noise amplification)"]
    assert data["unidentifiable"] == ["d1 + Z offset", "alpha6"]  # readable, deduplicated
    assert data["noise"] == 0.1 and data["noise_source"] == "noise sigma 0.1 mm (declared)"
    weak = {w["direction"]: w["sigma"] for w in data["weak"]}
    assert weak["d3 - d2"] > 10 and data["n_identified"] == 22 - len(weak)
    assert not any(
        " 1 " in text or text.startswith("1 ") for text in [*weak, *data["unidentifiable"]]
    )
    assert data["near_parallel"][0]["held"] == "d2"
    assert "add `beta: 0.0` to link 2 in robot.yaml" in data["near_parallel"][0]["change"]
    for key in (
        "parameters",
        "unknowns",
        "rank",
        "condition_number",
        "singular_values",
        "observability",
        "scale_observable",
        "minimal_set",
        "fixed",
    ):
        assert key in data


def test_command_line_reports_bad_input_in_one_line(paper_data, tmp_path, capsys):
    paths = paper_data.write(tmp_path)
    paths["touches.csv"].write_text(paths["touches.csv"].read_text().replace("X,", "W,", 1))
    code = main(
        [
            "identifiability",
            str(paths["robot.yaml"]),
            str(paths["touches.csv"]),
            "--planes",
            str(paths["planes.yaml"]),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert (
        "touches.csv:2, field 'plane': plane 'W' (1 touch(es), first here) is not defined in" in err
    )


def test_fewer_residuals_than_unknowns_keeps_the_whole_null_space():
    from planecal.models.simulate import paper_spec, simulate

    ds = simulate(paper_spec(seed=2, touches_per_plane=8))
    rep = report(ds, "aligned-difference")
    assert (rep.n_residuals, rep.n_unknowns) == (21, 24) and rep.rank <= 21
    assert rep.unidentifiable[:3] == PAPER_NULLS
    assert len(rep.fixed) == 24 - len(rep.minimal_set) >= 24 - rep.rank
