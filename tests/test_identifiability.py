"""Identifiability analysis: the paper setup's known null directions and the scale gauge."""

import json

from planecal.experiments.cli import main
from planecal.models.identifiability import analyze
from planecal.models.problem import build_problem

PAPER_NULLS = ["d1", "d3 - d2", "alpha6"]
SCALE = "length scale (all lengths and unknown plane offsets in proportion)"


def report(ds, formulation, planes=None):
    return analyze(build_problem(ds.nominal, planes or ds.planes, ds.touches, formulation, free="all"))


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
    assert rep.unidentifiable == ["d1 + offset_Z+Z2", "d3 - d2", "alpha6"]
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
    code = main(["identifiability", str(paths["robot.yaml"]), str(paths["touches.csv"]), "--planes",
                 str(paths["planes.yaml"]), "--formulation", "aligned-difference", "--json"])
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert data["parameters"][:4] == ["a1", "d1", "alpha1", "theta1"] and len(data["parameters"]) == 24
    assert data["rank"] == 20 and isinstance(data["condition_number"], float)
    assert "d3 - d2" in data["unidentifiable"] and data["scale_observable"] is False
    main(["identifiability", str(paths["robot.yaml"]), str(paths["touches.csv"]), "--planes",
          str(paths["planes.yaml"])])
    text = capsys.readouterr().out
    assert "NOT observable" in text and "d3 - d2" in text


def test_command_line_reports_bad_input_in_one_line(paper_data, tmp_path, capsys):
    paths = paper_data.write(tmp_path)
    paths["touches.csv"].write_text(paths["touches.csv"].read_text().replace("X,", "W,", 1))
    code = main(["identifiability", str(paths["robot.yaml"]), str(paths["touches.csv"]), "--planes",
                 str(paths["planes.yaml"])])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "touches.csv:2, field 'plane': plane 'W' (1 touch(es), first here) is not defined in" in err


def test_fewer_residuals_than_unknowns_keeps_the_whole_null_space():
    from planecal.models.simulate import paper_spec, simulate

    ds = simulate(paper_spec(seed=2, touches_per_plane=8))
    rep = report(ds, "aligned-difference")
    assert (rep.n_residuals, rep.n_unknowns) == (21, 24) and rep.rank <= 21
    assert rep.unidentifiable[:3] == PAPER_NULLS
    assert len(rep.fixed) == 24 - len(rep.minimal_set) >= 24 - rep.rank
