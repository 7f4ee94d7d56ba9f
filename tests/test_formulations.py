"""Formulations as objects, plane groups and the identifiable free set."""

import numpy as np

from planecal.models.build import build_problem
from planecal.models.formulations import FORMULATIONS, Formulation
from planecal.models.identifiability import analyze, identifiable_problem
from planecal.models.noise import NoiseModel
from planecal.models.planes import fit_planes


def test_every_formulation_is_one_registered_class(paper_data_gauge):
    ds = paper_data_gauge
    for name, cls in FORMULATIONS.items():
        assert issubclass(cls, Formulation) and cls.name == name
        problem = build_problem(
            ds.nominal, ds.planes, ds.touches, name, free="all", noise=NoiseModel(1e-5, 0.1)
        )
        assert problem.formulation == name and problem.has_unknown_planes == cls.estimates_planes


def test_fit_planes_is_the_start_of_point_to_plane(paper_data_gauge):
    ds = paper_data_gauge
    problem = build_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane", free=[])
    fits, start = fit_planes(ds.nominal, ds.planes, ds.touches), problem.planes_at(problem.x0)
    assert fits.keys() == start.keys()
    for label, (normal, offset) in fits.items():
        np.testing.assert_array_equal(normal, start[label][0])
        assert offset == start[label][1]


def test_identifiable_problem_shares_the_plane_groups(paper_data):
    ds = paper_data
    problem, full, report = identifiable_problem(
        ds.nominal, ds.planes, ds.touches, "point-to-plane", ridge=1e-3
    )
    assert problem.groups is full.groups and full.free_names == ds.nominal.parameter_names
    assert problem.free_names == report.minimal_set == analyze(full).minimal_set
    default = build_problem(ds.nominal, ds.planes, ds.touches, ridge=1e-3)
    assert default.free_names == problem.free_names
    np.testing.assert_array_equal(default.ridge, problem.ridge)
