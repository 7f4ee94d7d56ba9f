"""The small-data model choice's refits, cold (each fold solved from the nominal robot) against
warm (from the candidate's fit on all touches, moved by the downdated Gauss-Newton step), and
what the warm start changes in the choice.

    python benchmarks/bench_model_choice.py [--repeats 5] [--solver lm] [--no-folds]
        [--process | --only-process] [--busy]

Cases: the 15-joint chain of ``tests/test_small_data.py`` touching one table 21-29 times (63
parameters, leave-one-out), the paper's PUMA on two planes of 12 touches (leave-one-out, two
touches a fold), and the paper's PUMA case (160 touches; not small data, so ``calibrate`` makes
no model choice there: the choice is run on its minimal set directly, 5-fold).

Cold and warm runs alternate, ``repeats`` times; the figures are medians and their ratio:

- the model choice alone (``choose_model`` on the arguments ``calibrate`` passes it), CPU and
  wall time, in this process;
- agreement: the chosen model, each candidate's held-out RMS (relative difference at most
  RMS_TOLERANCE; exit status 1 otherwise), the gain's t; which refits started from the
  downdated step, from the fit, or fell back to cold;
- per fold (not with ``--no-folds``): the refits' parameter and cost differences and iterations;
  the Gauss-Newton step at the downdated start against the downdate step itself, and the
  held-out distances the downdated start alone would give against the refit's (how far the
  model is from linear); and how far the cold and the warm held-out RMS lie from that of refits
  polished to their minimum by POLISH Gauss-Newton steps (the solver's own tolerance on it);
- ``--process``: whole ``planecal calibrate`` processes on the 21-touch chain, CPU (user +
  system) and wall, in the default environment and with OPENBLAS_NUM_THREADS=1; ``--busy`` times
  them again beside two busy processes.
"""

from __future__ import annotations

import argparse
import copy
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# relative: the held-out RMS of warm and cold refits agree to this.  lm's stops leave each about
# 1e-6 from the polished minimum's where a minimal set's weak directions are loose
RMS_TOLERANCE = 1e-5
POLISH = 8  # Gauss-Newton steps that polish a refit to its minimum
# the child process that runs ``planecal calibrate`` with the model choice's refits cold or warm
CHILD = (
    "import functools, sys\n"
    "from planecal.calibration import evaluation, model_choice\n"
    "model_choice.Refits = functools.partial(evaluation.Refits, warm=sys.argv.pop(1) == 'warm')\n"
    "from planecal.cli import entry\n"
    "raise SystemExit(entry())\n"
)


def cases():
    """(name, data set, whether calibrate makes the model choice itself)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_small_data import table_case

    from planecal.models.simulate import paper_spec, simulate

    for touches, seed in [(21, 0), (29, 1), (25, 2), (21, 3), (25, 4), (29, 5)]:
        yield f"chain15, {touches} touches, seed {seed}", table_case(touches, seed), True
    spec = paper_spec(robot="puma560-paper", touches_per_plane=12, seed=1)
    yield "PUMA, 2 planes x 12 touches", simulate(replace(spec, planes=spec.planes[:2])), True
    paper = simulate(paper_spec(gauge=True, encoder_noise=1e-5, seed=5))
    yield "PUMA paper case, 160 touches", paper, False


def choice_arguments(ds, solver: str, chosen_by_calibrate: bool):
    """The arguments ``calibrate`` passes ``choose_model`` (for the paper case, which has none:
    its minimal identifiable set, no declared noise, the default prior scales)."""
    import planecal
    from planecal.calibration import fit
    from planecal.models.identifiability import identifiable_problem
    from planecal.models.priors import PriorScales
    from planecal.solvers import get_solver

    if not chosen_by_calibrate:
        minimal = identifiable_problem(ds.nominal, ds.planes, ds.touches, "point-to-plane")[0]
        return (minimal, get_solver(solver), None, PriorScales(), ())
    seen, choose = {}, fit.choose_model

    def spy(*args):
        seen["args"] = copy.deepcopy(args)
        return choose(*args)

    fit.choose_model = spy
    try:
        planecal.calibrate(ds.nominal, ds.planes, ds.touches, solver=solver)
    finally:
        fit.choose_model = choose
    return seen["args"]


def run_choice(args, warm: bool):
    """choose_model on a fresh copy of ``args``: (selection, what its held_out saw: per candidate
    its Refits, the held-out distances and the folds; CPU seconds, wall seconds)."""
    from planecal.calibration import evaluation, model_choice

    args = copy.deepcopy(args)
    held, real_held_out, real_refits = {}, model_choice.held_out, model_choice.Refits

    def spy(problems, solver, fold_of, given=None):
        held["distances"], why = real_held_out(problems, solver, fold_of, given)
        held["refits"], held["fold_of"] = given, fold_of
        return held["distances"], why

    model_choice.Refits = lambda *a, **k: evaluation.Refits(*a, **k, warm=warm)
    model_choice.held_out = spy
    try:
        cpu, wall = time.process_time(), time.perf_counter()
        _, selection, _ = model_choice.choose_model(*args)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    finally:
        model_choice.Refits, model_choice.held_out = real_refits, real_held_out
    return selection, held, cpu, wall


def agreement(cold, warm) -> dict:
    """What the warm refits changed: the choice, the held-out RMS, the gain's t and distances."""
    (s0, h0, *_), (s1, h1, *_) = cold, warm
    a, b = np.array(s0.held_rms, float), np.array(s1.held_rms, float)
    both = np.isfinite(a) & np.isfinite(b)
    d0, d1 = h0["distances"], h1["distances"]
    scored = np.isfinite(d0) & np.isfinite(d1)
    t0 = s0.gain.t if s0.gain is not None else np.nan
    t1 = s1.gain.t if s1.gain is not None else np.nan
    return {
        "same choice": s0.chosen == s1.chosen and np.array_equal(np.isnan(a), np.isnan(b)),
        "rms rel": float(np.max(np.abs(a - b)[both] / a[both], initial=0.0)),
        "distance": float(np.max(np.abs(d0 - d1)[scored], initial=0.0)),
        "t rel": abs(t0 - t1) / abs(t0) if np.isfinite(t0) else 0.0,
        "counts": [r.counts for r in h1["refits"] if r.problem.n_params],
    }


def polish(problem, x) -> np.ndarray:
    """``x`` moved by POLISH undamped Gauss-Newton steps (least squares on [J; sqrt(Lambda)])."""
    x = np.array(x, dtype=float)
    root = np.sqrt(problem.ridge)
    for _ in range(POLISH):
        r, J = problem.residual_jacobian(x)
        stacked, rhs = np.vstack([J, np.diag(root)]), np.concatenate([r, root * x])
        x -= np.linalg.lstsq(stacked, rhs, rcond=None)[0]
    return x


def per_fold(args, solver_name: str) -> tuple[list[dict], list[tuple]]:
    """Per fitted candidate and fold: the cold and warm refits' parameter and cost differences and
    iterations, the Gauss-Newton step at the downdated start over the downdate step, and the
    largest held-out distance error of the downdated start alone (relative to the refit's
    largest distance).  And per fitted candidate (n_params, held-out RMS of the cold refits, of
    the warm ones, of the warm ones polished)."""
    from planecal.calibration import evaluation
    from planecal.models.planes import fit_planes
    from planecal.models.tips import plane_deviations
    from planecal.solvers import get_solver

    solver = get_solver(solver_name)
    _, held_info, *_ = run_choice(args, warm=True)
    fold_of, found, scores = held_info["fold_of"], [], []
    for refits in held_info["refits"]:
        p = refits.problem
        if not p.n_params:
            continue
        cold_refits = evaluation.Refits(p, solver, warm=False)
        distances = {k: np.full(len(p.touches), np.nan) for k in ("cold", "warm", "polished")}
        for k in np.unique(fold_of[fold_of >= 0]):
            rows, done_cold = np.flatnonzero(fold_of == k), refits.counts["cold"]
            warm, _ = refits.without(rows)
            started_warm = refits.counts["cold"] == done_cold
            cold, _ = cold_refits.without(rows)
            if warm is None or cold is None:
                continue
            train = p.touches.subset(np.setdiff1d(np.arange(len(p.touches)), rows))
            sub = refits._subproblem(train)  # the warm refit's problem (the parent's planes)

            def held(robot, rows=rows, train=train, p=p):
                planes = fit_planes(robot, p.judged_planes, train)
                return plane_deviations(robot, p.touches.subset(rows), planes)

            truth = held(cold.robot)
            distances["cold"][rows], distances["warm"][rows] = truth, held(warm.robot)
            row = {
                "dp": float(np.max(np.abs(warm.robot.parameters - cold.robot.parameters))),
                "dcost": (warm.cost - cold.cost) / cold.cost,
                "iterations": (cold.iterations, warm.iterations),
            }
            if started_warm:  # x in the warm refit's problem's terms
                distances["polished"][rows] = held(sub.robot_at(polish(sub, warm.x)))
            if refits._rows is not None and refits._start(rows)[2]:
                start = refits._start(rows)[0]
                at = sub.started_at(start)
                factor = at.factor(start)
                A = factor.gram + np.diag(p.ridge)
                step = np.linalg.solve(A, -(factor.gradient + p.ridge * start))
                row["gn/downdate"] = float(
                    np.linalg.norm(step) / np.linalg.norm(start - refits.fit.x)
                )
                error = np.max(np.abs(np.abs(held(at.robot_at(start))) - np.abs(truth)))
                row["alone rel"] = float(error / np.max(np.abs(truth)))
            found.append(row)
        scored = fold_of >= 0
        if np.isfinite(distances["polished"][scored]).all():
            rms = {k: float(np.sqrt(np.mean(v[scored] ** 2))) for k, v in distances.items()}
            scores.append((p.n_params, rms["cold"], rms["warm"], rms["polished"]))
    return found, scores


def report_folds(arguments, solver: str) -> None:
    rows, scores = per_fold(arguments, solver)
    if rows:
        dp, dcost = max(r["dp"] for r in rows), max(abs(r["dcost"]) for r in rows)
        cold_it = sum(r["iterations"][0] for r in rows)
        warm_it = sum(r["iterations"][1] for r in rows)
        line = (
            f"    {len(rows)} refits: max |dp| {dp:.1e}, max |dcost|/cost {dcost:.1e}, "
            f"iterations {cold_it} cold / {warm_it} warm"
        )
        gn = [r["gn/downdate"] for r in rows if "gn/downdate" in r]
        alone = [r["alone rel"] for r in rows if "alone rel" in r]
        if gn:
            line += (
                f"; |GN step after the downdate| / |downdate| median {statistics.median(gn):.2g} "
                f"(max {max(gn):.2g}); the downdated start alone: held-out distance error "
                f"median {statistics.median(alone):.1e} (max {max(alone):.1e})"
            )
        print(line)
    for n_params, cold, warm, polished in scores:
        print(
            f"    {n_params} parameters: held-out RMS from the polished minimum's, cold "
            f"{abs(cold - polished) / polished:.1e}, warm {abs(warm - polished) / polished:.1e}"
        )


def process_times(files: list[str], repeats: int) -> dict:
    """Median CPU and wall seconds of whole ``planecal calibrate`` processes per (environment,
    refits), the four interleaved ``repeats`` times."""
    runs = {}
    for _ in range(repeats):
        for blas in ("default", "OPENBLAS_NUM_THREADS=1"):
            env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
            if blas != "default":
                env["OPENBLAS_NUM_THREADS"] = "1"
            for refits in ("cold", "warm"):
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                wall = time.perf_counter()
                subprocess.run(
                    [sys.executable, "-c", CHILD, refits, "calibrate", *files],
                    env=env,
                    check=True,
                    stdout=subprocess.DEVNULL,
                    cwd=tempfile.gettempdir(),
                )
                wall = time.perf_counter() - wall
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
                runs.setdefault((blas, refits), []).append((cpu, wall))
    return {key: tuple(statistics.median(v) for v in zip(*values)) for key, values in runs.items()}


def report_processes(repeats: int, beside_busy: bool) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_small_data import table_case

    paths = table_case(21, 0).write(Path(tempfile.mkdtemp(prefix="bench_model_choice_")))
    files = [str(paths["robot.yaml"]), str(paths["touches.csv"]), "--planes"]
    files.append(str(paths["planes.yaml"]))
    for busy in (False, True) if beside_busy else (False,):
        spin = [sys.executable, "-c", "while True: pass"]
        others = [subprocess.Popen(spin) for _ in range(2)] if busy else []
        try:
            medians = process_times(files, repeats)
        finally:
            for other in others:
                other.kill()
                other.wait()
        where = "beside two busy processes" if busy else "no added load"
        print(f"whole planecal calibrate, chain15 21 touches, {where}, medians (cold -> warm):")
        for blas in ("default", "OPENBLAS_NUM_THREADS=1"):
            (c_cpu, c_wall), (w_cpu, w_wall) = medians[(blas, "cold")], medians[(blas, "warm")]
            print(
                f"    {blas:<24} CPU {c_cpu:.3f} -> {w_cpu:.3f} s ({w_cpu / c_cpu:.2f}), "
                f"wall {c_wall:.3f} -> {w_wall:.3f} s ({w_wall / c_wall:.2f})"
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--solver", default="lm")
    parser.add_argument("--no-folds", action="store_true", help="skip the per-fold comparison")
    parser.add_argument("--process", action="store_true", help="time whole calibrate processes")
    parser.add_argument("--only-process", action="store_true", help="time processes only")
    parser.add_argument("--busy", action="store_true", help="and beside two busy processes")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}, solver {args.solver}, {args.repeats} repeats")
    failed = False
    for name, ds, by_calibrate in [] if args.only_process else cases():
        arguments = choice_arguments(ds, args.solver, by_calibrate)
        times, last = {True: [], False: []}, {}
        for _ in range(args.repeats):
            for warm in (False, True):
                last[warm] = run_choice(arguments, warm)
                times[warm].append(last[warm][2:])
        (cold_cpu, cold_wall), (warm_cpu, warm_wall) = (
            tuple(statistics.median(v) for v in zip(*times[w])) for w in (False, True)
        )
        agree = agreement(last[False], last[True])
        failed |= not (agree["same choice"] and agree["rms rel"] <= RMS_TOLERANCE)
        chosen = last[True][0]
        print(
            f"{name}: model choice CPU {cold_cpu * 1e3:.1f} -> {warm_cpu * 1e3:.1f} ms "
            f"({warm_cpu / cold_cpu:.2f}), wall {cold_wall * 1e3:.1f} -> {warm_wall * 1e3:.1f} ms "
            f"({warm_wall / cold_wall:.2f}); chosen {chosen.names[chosen.chosen]!r}, same "
            f"{agree['same choice']}; held-out RMS rel. diff {agree['rms rel']:.1e} (tolerance "
            f"{RMS_TOLERANCE:.0e}), max distance diff {agree['distance']:.1e}, gain t rel. diff "
            f"{agree['t rel']:.1e}; refits {agree['counts']}"
        )
        if not args.no_folds:
            report_folds(arguments, args.solver)
    if args.process or args.only_process:
        report_processes(args.repeats, args.busy)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
