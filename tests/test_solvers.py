"""The one correctness test: every registered back-end x every problem case, one tolerance table.

Cases are simulated once per module with fixed seeds (PUMA 560, paper setup, 40 touches per
plane, a gauge plane Z2 200 mm above Z).  Only the parameters of the identifiable free set are
perturbed, so in the noise-free cases the truth is exactly representable and every back-end
must find it; noisy cases are bounded relative to the noise; with false triggers only
``huber`` must stay accurate and the test shows by how much the squared-loss back-ends lose.
Run with ``-s`` to see the per-solver scores.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from planecal import solvers
from planecal.experiments.metrics import identifiable_parameter_error, identifiable_position_rms
from planecal.models.build import build_problem
from planecal.models.problem import Problem
from planecal.models.simulate import SimulatedDataset, SimulatedPlane, paper_spec, simulate
from planecal.solvers.base import Solver

SEED = 0
TILT = np.array([1.0, 0.3, 0.6]) / np.linalg.norm([1.0, 0.3, 0.6])
TILTED_PLANE = SimulatedPlane("T", tuple(TILT), 450.0, normal_known=False)
NOISE = {"encoder_noise": 1e-5}  # rad, with the standard 1 mm probe step (0.1 mm retract)
EXACT = {"probe_step": 1e-9}  # quantisation ~1e-10 mm: noise-free

# case -> (formulation, simulation overrides, extra planes)
CASES = {
    "exact-point-to-plane": ("point-to-plane", EXACT, ()),
    "exact-aligned-difference": ("aligned-difference", EXACT, ()),
    "noisy-point-to-plane": ("point-to-plane", NOISE, ()),
    "noisy-aligned-difference": ("aligned-difference", NOISE, ()),
    "tilted-unknown-plane": ("point-to-plane", EXACT, (TILTED_PLANE,)),
    "false-triggers": ("point-to-plane", {**NOISE, "false_trigger_rate": 0.05}, ()),
    "noisy-weighted-point-to-plane": ("weighted-point-to-plane", NOISE, ()),
}


@dataclass(frozen=True)
class Limits:
    """Bounds on the scores: ``most`` are upper bounds, ``least`` lower bounds."""

    most: dict[str, float] = field(default_factory=dict)
    least: dict[str, float] = field(default_factory=dict)


# Scores: param_rel = identifiable parameter error / induced size; position = held-out
# identifiable position RMS (mm, 200 configurations); normal (rad) / offset (mm) = worst plane
# estimate; loss_vs_huber = position / huber's position on the same case.
EXACT_LIMITS = Limits(most={"param_rel": 1e-6, "position": 1e-4})
# Noisy: the 0.1 mm retract step leaves each touch uniformly 0-0.1 mm off its plane (std
# 0.029 mm) and the 1e-5 rad encoder noise adds ~0.01 mm.  Measured on this seed, point-to-plane:
# every squared-loss back-end param_rel 0.093, position 0.032 mm (plain Gauss-Newton on seeds 1,
# 2: 0.033, 0.041 mm); huber 0.098, 0.036 mm.  Aligned-difference (each Z2 touch also paired
# with a Z touch across the gauge): param_rel 0.097, position 0.032 mm, huber 0.088, 0.033 mm.
# The bounds allow ~1.5x the measured values.
NOISY_LIMITS = Limits(most={"param_rel": 0.15, "position": 0.05})
CASE_LIMITS = {
    "exact-point-to-plane": EXACT_LIMITS,
    "exact-aligned-difference": EXACT_LIMITS,
    "noisy-point-to-plane": NOISY_LIMITS,
    "noisy-aligned-difference": NOISY_LIMITS,
    "noisy-weighted-point-to-plane": NOISY_LIMITS,
    "tilted-unknown-plane": Limits(most={**EXACT_LIMITS.most, "normal": 1e-8, "offset": 1e-6}),
    # 7 of 160 touches triggered 1-5 mm early: every squared-loss back-end measured 0.34 mm
    # held-out RMS and param_rel 1.4, huber 0.018 mm and 0.044 (19x better; on seeds 1-5, with
    # 3-14 false triggers, lm / huber = 6.7-17.5x): the others must lose at least 5x.
    "false-triggers": Limits(least={"loss_vs_huber": 5.0}),
}
# huber must keep the clean noisy case's accuracy despite the false triggers (seeds 1-5 gave
# 0.037-0.074 mm: Huber bounds each outlier's pull but the one-sided triggers still bias it).
SOLVER_LIMITS = {
    ("huber", "false-triggers"): NOISY_LIMITS,
}
# Plug-in back-ends (a separate package's entry point), each with the fixture that makes its
# package discoverable: the trf back-end of tests/plugins (docs/backends.md).
PLUGINS = {"trf": "trf_plugin"}


def limits_for(solver: str, case: str) -> Limits:
    return SOLVER_LIMITS.get((solver, case), CASE_LIMITS[case])


@dataclass
class Case:
    data: SimulatedDataset
    problem: Problem  # the identifiable free set
    problem_all: Problem  # every parameter free: for the identifiable-subspace metrics


def build_case(name: str) -> Case:
    formulation, overrides, extra = CASES[name]
    spec = paper_spec(gauge=True, seed=SEED, **overrides)
    spec = replace(spec, planes=spec.planes + extra)
    # the free set is chosen once, on a first simulation, and only it is perturbed: the truth is
    # then exactly representable (QR pivoting could pick another of tied columns such as d2/d3
    # on the perturbed data)
    probe = simulate(spec)
    noise = spec.noise_model()  # what weighted-point-to-plane weighs by; the others ignore it
    free = build_problem(
        probe.nominal, probe.planes, probe.touches, formulation, noise=noise
    ).free_names
    data = simulate(replace(spec, perturbed=tuple(free)))
    return Case(
        data,
        build_problem(data.nominal, data.planes, data.touches, formulation, free=free, noise=noise),
        build_problem(
            data.nominal, data.planes, data.touches, formulation, free="all", noise=noise
        ),
    )


@pytest.fixture(scope="module")
def case_of():
    """Each case, simulated on first use."""
    built = {}

    def get(name: str) -> Case:
        if name not in built:
            built[name] = build_case(name)
        return built[name]

    return get


@pytest.fixture(scope="module")
def solved(case_of):
    """(result, the (setup, solve) times of each back-end pass it took) per (solver, case), each
    solved once; a weighted problem takes one pass more per reweight."""
    done = {}

    def run(solver: str, case: str):
        if (solver, case) not in done:
            passes, solve_once = [], Solver.solve_once

            def counted(self, problem):
                result = solve_once(self, problem)
                passes.append((result.setup_time, result.solve_time))  # its own, as returned
                return result

            with pytest.MonkeyPatch.context() as patch:
                patch.setattr(Solver, "solve_once", counted)
                result = solvers.get_solver(solver).solve(case_of(case).problem)
            done[solver, case] = (result, passes)
        return done[solver, case]

    return run


def plane_errors(case: Case, result) -> dict[str, float]:
    """Worst normal (rad) and offset (mm) error of the estimated planes, up to the normal's sign."""
    normal, offset = 0.0, 0.0
    for label, (n, c) in case.problem.planes_at(result.x).items():
        n_true, c_true = case.data.true_planes[label]
        sign = np.sign(n @ n_true)
        normal, offset = (
            max(normal, np.linalg.norm(sign * n - n_true)),
            max(offset, abs(sign * c - c_true)),
        )
    return {"normal": normal, "offset": offset}


def scores(case: Case, result, huber_position=None) -> dict[str, float]:
    data = case.data
    out = {
        "param_rel": identifiable_parameter_error(case.problem_all, result.robot, data.actual)[
            "param_error_rel"
        ],
        "position": identifiable_position_rms(
            case.problem_all, result.robot, data.actual, data.test_q
        ),
        **plane_errors(case, result),
    }
    if huber_position is not None:
        out["loss_vs_huber"] = out["position"] / huber_position
    return out


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("solver", list(dict.fromkeys([*solvers.available(), *PLUGINS])))
def test_solver_on_case(solver, case, case_of, solved, request):
    if solver in PLUGINS:  # its package made discoverable for this test (conftest.py)
        request.getfixturevalue(PLUGINS[solver])
    the_case = case_of(case)
    reason = solvers.get_solver(solver).unsupported_reason(the_case.problem)
    if reason:
        pytest.skip(reason)
    limits = limits_for(solver, case)
    huber_position = None
    if "loss_vs_huber" in limits.least:
        if "huber" not in solvers.available():
            pytest.skip(
                "the loss from false triggers is measured against huber, which is not installed"
            )
        huber_position = scores(the_case, solved("huber", case)[0])["position"]
    result, passes = solved(solver, case)
    score = scores(the_case, result, huber_position)
    print(
        f"\n{solver} on {case}: {result.status.value} in {result.iterations} iterations, setup "
        f"{result.setup_time * 1e3:.1f} ms, solve {result.solve_time * 1e3:.1f} ms; "
        + ", ".join(f"{k} {v:.3g}" for k, v in score.items())
    )

    assert result.ok, result.message
    assert len(passes) == 1 + result.info.get("reweights", 0) and result.iterations >= 1
    assert np.all(np.asarray(passes) >= 0)
    # the result's times are those of every pass
    assert (result.setup_time, result.solve_time) == pytest.approx(np.sum(passes, axis=0))
    history = np.asarray(result.history)
    assert len(history) and np.all(np.isfinite(history))
    assert history[-1] <= history[0]
    if len(history) > 1:  # settled: the last iteration did not raise the cost
        assert history[-1] <= history[-2] * (1 + 1e-6) + 1e-12 * history[0]
    too_large = {k: (score[k], bound) for k, bound in limits.most.items() if not score[k] <= bound}
    too_small = {k: (score[k], bound) for k, bound in limits.least.items() if not score[k] >= bound}
    assert not too_large, f"score above its bound (score, bound): {too_large}"
    assert not too_small, f"score below its bound (score, bound): {too_small}"
