"""The common problem spec: residuals, analytic Jacobians, plane unknowns, gauges, ridge, bounds."""

import numpy as np
import pytest

from planecal.models.build import build_problem
from planecal.models.data import Gauge, PlaneSet, PlaneSpec, TouchSet
from planecal.models.errors import InputError
from planecal.models.formulations import FORMULATIONS
from planecal.models.noise import NoiseModel

NOISE = NoiseModel(encoder=1e-5, retract_step=0.1)  # what weighted-point-to-plane weighs by


def unknown_pose(planes):
    return PlaneSet({k: PlaneSpec(k) for k in planes.planes}, planes.gauges)


def finite_difference_jacobian(problem, x, h=1e-5):
    cols = []
    for j in range(problem.n_unknowns):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((problem.residual(x + e) - problem.residual(x - e)) / (2 * h))
    return np.array(cols).T


CASES = [(f, False) for f in FORMULATIONS] + [("point-to-plane", True)]


@pytest.mark.parametrize("formulation,unknown_planes", CASES)
def test_analytic_jacobian_matches_finite_differences(
    paper_data_gauge, formulation, unknown_planes
):
    ds = paper_data_gauge
    planes = unknown_pose(ds.planes) if unknown_planes else ds.planes
    problem = build_problem(ds.nominal, planes, ds.touches, formulation, free="all", noise=NOISE)
    x = np.random.default_rng(1).normal(0.0, 1.0, problem.n_unknowns)
    r, J = problem.residual_jacobian(x)
    np.testing.assert_array_equal(r, problem.residual(x))
    assert J.shape == (problem.n_residuals, problem.n_unknowns)
    np.testing.assert_allclose(
        J, finite_difference_jacobian(problem, x), atol=1e-6 * np.abs(J).max()
    )


def test_residual_shapes_and_plane_unknowns(paper_data_gauge):
    ds = paper_data_gauge
    m = len(ds.touches)
    sizes = {
        f: build_problem(ds.nominal, ds.planes, ds.touches, f, free="all", noise=NOISE).n_residuals
        for f in FORMULATIONS
    }
    # aligned: 39 consecutive pairs on each of X, Y, Z, Z2 plus 40 pairs across the Z-Z2 gauge
    assert sizes == {
        "aligned-difference": m - 4 + 40,
        "normal-consistency": 3 * (m - 12),
        "point-to-plane": m,
        "weighted-point-to-plane": m,
    }
    known = build_problem(ds.nominal, ds.planes, ds.touches, free="all")
    assert known.plane_names == ["offset_X", "offset_Y", "offset_Z+Z2"]
    unknown = build_problem(ds.nominal, unknown_pose(ds.planes), ds.touches, free="all")
    assert len(unknown.plane_names) == 9 and unknown.has_unknown_planes


def test_point_to_plane_is_zero_at_the_truth(paper_data_gauge):
    """With a noise-free (1e-9 mm quantisation) truth inserted, every residual vanishes."""
    from planecal.models.simulate import paper_spec, simulate

    ds = simulate(paper_spec(gauge=True, probe_step=1e-9, seed=4))
    problem = build_problem(ds.nominal, ds.planes, ds.touches, free="all")
    x = np.zeros(problem.n_unknowns)
    x[: problem.n_params] = (ds.actual.parameters - ds.nominal.parameters) / problem.param_scale
    _, offsets = problem.plane_state(np.zeros(len(problem.plane_names)))
    for g, grp in enumerate(problem.groups):
        x[problem.n_params + problem.offset_slot[g]] = ds.true_planes[grp.labels[0]][1] - offsets[g]
    assert np.abs(problem.residual(x)).max() < 1e-6
    planes = problem.planes_at(x)
    assert planes["Z2"][1] == pytest.approx(ds.true_planes["Z2"][1], abs=1e-9)


def test_gauge_ties_offsets_and_plane_fits_start_close(paper_data_gauge):
    ds = paper_data_gauge
    problem = build_problem(ds.nominal, ds.planes, ds.touches, free="all")
    planes = problem.planes_at(problem.x0)
    assert planes["Z2"][1] - planes["Z"][1] == pytest.approx(200.0)
    tilted = build_problem(ds.nominal, unknown_pose(ds.planes), ds.touches, free="all")
    for label, (normal, _) in tilted.planes_at(tilted.x0).items():
        assert abs(normal @ ds.true_planes[label][0]) > 0.999


def test_identifiable_free_set_is_full_rank(paper_data):
    ds = paper_data
    for formulation in FORMULATIONS:
        problem = build_problem(ds.nominal, ds.planes, ds.touches, formulation, noise=NOISE)
        s = np.linalg.svd(problem.jacobian(problem.x0), compute_uv=False)
        assert s[-1] / s[0] > 1e-6, formulation
        assert "d1" not in problem.free_names and "alpha6" not in problem.free_names


def test_ridge_bounds_and_scaling(paper_data):
    ds = paper_data
    problem = build_problem(
        ds.nominal,
        ds.planes,
        ds.touches,
        free="all",
        ridge={"a2": 2.0},
        bounds={"a2": (-1.0, 1.0), "alpha2": (-0.01, 0.01)},
    )
    k_a, k_alpha = problem.unknown_names.index("a2"), problem.unknown_names.index("alpha2")
    assert problem.ridge[k_a] == 2.0 and problem.ridge.sum() == 2.0
    assert problem.upper[k_alpha] == pytest.approx(0.01 * ds.nominal.reach)
    x = np.zeros(problem.n_unknowns)
    x[k_alpha] = ds.nominal.reach * 1e-3
    assert problem.parameter_errors(x)["alpha2"] == pytest.approx(1e-3)
    assert problem.cost(x) == pytest.approx(0.5 * np.sum(problem.residual(x) ** 2))


def test_collapse_direction_shrinks_lengths(paper_data):
    """Every tip at the origin is coplanar: the residual of the difference model vanishes there."""
    ds = paper_data
    problem = build_problem(ds.nominal, ds.planes, ds.touches, "aligned-difference", free="all")
    x = -problem.length_direction()
    assert problem.length_ratio(x) == pytest.approx(0.0, abs=1e-12)
    assert np.abs(problem.residual(x)).max() < 1e-9


def test_bad_problem_requests_raise(paper_data):
    ds = paper_data
    with pytest.raises(InputError, match="unknown formulation 'planar'"):
        build_problem(ds.nominal, ds.planes, ds.touches, "planar")
    with pytest.raises(InputError, match=r"field 'planes\.X\.normal': aligned-difference needs"):
        build_problem(ds.nominal, unknown_pose(ds.planes), ds.touches, "aligned-difference")
    with pytest.raises(InputError, match="unknown parameter"):
        build_problem(ds.nominal, ds.planes, ds.touches, free=["a9"])
    with pytest.raises(InputError, match="field 'bounds': lower bound above upper bound for a2"):
        build_problem(ds.nominal, ds.planes, ds.touches, free="all", bounds={"a2": (1.0, -1.0)})
    for ridge in (-5.0, float("nan")):
        with pytest.raises(InputError, match="field 'ridge': the ridge"):
            build_problem(ds.nominal, ds.planes, ds.touches, ridge=ridge)
    repeated = TouchSet(
        ds.touches.labels,
        np.vstack([ds.touches.q[:1], ds.touches.q[:-1]]),
        "t.csv",
        np.arange(2, len(ds.touches) + 2),
    )
    with pytest.raises(
        InputError,
        match=r"t\.csv, field 'plane': three consecutive touches .* \(lines 2, 3, 4, 5\)",
    ):
        build_problem(ds.nominal, ds.planes, repeated, "normal-consistency")
    with pytest.raises(InputError, match="not a free unknown"):
        build_problem(ds.nominal, ds.planes, ds.touches, ridge={"offset_X": 1.0})
    missing = PlaneSet({"X": ds.planes.planes["X"]}, [])
    with pytest.raises(InputError, match="does not define"):
        build_problem(ds.nominal, missing, ds.touches)
    twice = PlaneSet(ds.planes.planes, [Gauge("X", "Y", 1.0), Gauge("Y", "X", 1.0)])
    with pytest.raises(InputError, match="tie the planes X, Y in a loop"):
        build_problem(ds.nominal, twice, ds.touches)


def test_batched_kinematics_equals_one_problem_at_a_time():
    from planecal.models.build import batch_residual, batch_residual_jacobian
    from planecal.models.simulate import paper_spec, simulate

    problems = []
    for seed in range(3):
        ds = simulate(paper_spec(gauge=True, seed=seed, touches_per_plane=10))
        problems.append(
            build_problem(ds.nominal, ds.planes, ds.touches, free=["a2", "d2", "theta3"])
        )
    X = np.random.default_rng(0).normal(0.0, 1.0, (3, problems[0].n_unknowns))
    for p, x, (r, J), r_only in zip(
        problems, X, batch_residual_jacobian(problems, X), batch_residual(problems, X)
    ):
        r1, J1 = p.residual_jacobian(x)
        np.testing.assert_array_equal(r, r1)
        np.testing.assert_array_equal(J, J1)
        np.testing.assert_array_equal(r_only, r1)


@pytest.mark.parametrize("order", [("X", "X2", "Y", "Z"), ("X2", "Y", "Z", "X")])
def test_gauge_between_antiparallel_faces_whatever_the_file_order(order):
    """Two opposite faces of a block, 200 mm apart: X at x = 500 facing +x, X2 at x = 700 facing -x.
    The gauge's distance counts along its first plane's normal, in any listing order."""
    from planecal.models.simulate import SimulatedPlane, SimulationSpec, simulate

    faces = {
        "X": SimulatedPlane("X", (1.0, 0.0, 0.0), 500.0),
        "X2": SimulatedPlane("X2", (-1.0, 0.0, 0.0), -700.0),
        "Y": SimulatedPlane("Y", (0.0, 1.0, 0.0), 500.0),
        "Z": SimulatedPlane("Z", (0.0, 0.0, 1.0), 0.0),
    }
    ds = simulate(
        SimulationSpec(
            planes=tuple(faces[k] for k in order),
            gauges=(Gauge("X", "X2", 200.0),),
            touches_per_plane=15,
            probe_step=1e-9,
            seed=2,
        )
    )
    problem = build_problem(ds.nominal, ds.planes, ds.touches, free="all")
    x = np.zeros(problem.n_unknowns)
    x[: problem.n_params] = (ds.actual.parameters - ds.nominal.parameters) / problem.param_scale
    _, offsets = problem.plane_state(np.zeros(len(problem.plane_names)))
    for g, grp in enumerate(problem.groups):
        label = grp.labels[0]
        normal, offset = ds.true_planes[label]
        x[problem.n_params + problem.offset_slot[g]] = offset * (normal @ grp.normal) - offsets[g]
    assert np.abs(problem.residual(x)).max() < 1e-6


def test_one_blas_thread_finds_the_libraries_once(monkeypatch):
    """threadpoolctl's search of the loaded libraries (~3 ms) runs once, not at every factor, and
    BLAS already on one thread is left alone."""
    import sys
    import types

    from planecal.models import numerics

    class Pools:
        made, limits = 0, []

        def __init__(self):
            Pools.made += 1
            self.lib_controllers = [
                types.SimpleNamespace(num_threads=threads) for threads in (1, 2)
            ]

        def select(self, user_api):
            return self

        def limit(self, limits):
            Pools.limits.append(limits)
            return numerics.contextlib.nullcontext()

    monkeypatch.setitem(
        sys.modules, "threadpoolctl", types.SimpleNamespace(ThreadpoolController=Pools)
    )
    numerics._blas_pools.cache_clear()
    try:
        for _ in range(3):
            with numerics.one_blas_thread():
                pass
        assert Pools.made == 1 and Pools.limits == [1, 1, 1]
        numerics._blas_pools().lib_controllers[1].num_threads = 1
        with numerics.one_blas_thread():
            pass
        assert Pools.made == 1 and Pools.limits == [1, 1, 1]
    finally:
        numerics._blas_pools.cache_clear()
