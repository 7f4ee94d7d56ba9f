"""One trial, or a batch of trials of one setting: simulate each (setting, seed) once, then solve
and score it with every back-end, one ``runs.csv`` row each.  Pure functions of plain, picklable
data, so they run in worker processes and on Dask workers alike (see :mod:`.engines`)."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from planecal.experiments import metrics, stacked
from planecal.experiments.alignment import aligned_tips_many
from planecal.experiments.runs import FAILED, SKIPPED
from planecal.experiments.schema import SolverSpec, Trial
from planecal.models.data import TouchSet
from planecal.models.errors import one_line
from planecal.models.identifiability import identifiable_problem
from planecal.models.problem import Problem
from planecal.models.simulate import SimulatedDataset, simulate, simulate_many
from planecal.models.tips import Tips, prefetch_many, readings_of_all
from planecal.solvers.base import REGISTRY, Result, UnsupportedProblemError

Task = tuple[Trial, ...]  # one trial, or trials of one setting run as a batch


def can_batch(spec: SolverSpec) -> bool:
    """Whether the back-end solves many problems in one call (``solve_batch``)."""
    return REGISTRY[spec.backend].supports_batch


def run_task(task: Task) -> list[dict]:
    """The rows of one task (in a worker process, a Dask worker or here)."""
    return [row for part in task_parts(task) for row in part]


def task_parts(task: Task) -> Iterator[list[dict]]:
    """The rows of one task as they complete: a trial's at once, a batch's back-end by back-end
    (see :func:`batch_parts`), so a run killed mid-task keeps what was done."""
    if len(task) == 1:
        yield run_trial(task[0])
    else:
        yield from batch_parts(task)


@dataclass
class Prepared:
    """A trial's simulated data set and problems, shared by all its back-ends."""

    dataset: SimulatedDataset
    problem: Problem
    problem_all: Problem
    shared: dict
    tips: Tips = field(default_factory=Tips)  # the actual and nominal robots' tips


def run_trial(trial: Trial) -> list[dict]:
    """The rows of one trial: simulate (setting, seed) once, then solve and score per back-end.
    A back-end that raises or fails gives a failed row; one that cannot take the problem, a
    skipped row with the reason."""
    return run_batch((trial,))


def run_batch(trials: Sequence[Trial]) -> list[dict]:
    """The rows of trials (of one setting), those :func:`run_trial` gives for each; a back-end
    that can batch solves the problems of all the trials that need it in one call."""
    return [row for part in batch_parts(trials) for row in part]


def batch_parts(trials: Sequence[Trial]) -> Iterator[list[dict]]:
    """The rows of :func:`run_batch` as they complete: the failed rows of settings that could not
    be prepared, then per back-end its rows of every trial in one part (solved in one call where
    it batches, else one by one; scored together, :func:`score_many`)."""
    prepared = prepare_all(trials)
    failed = [i for i, p in enumerate(prepared) if isinstance(p, str)]
    if failed:
        yield [
            {**_row_base(trials[i], spec), "status": FAILED, "message": prepared[i]}
            for i in failed
            for spec in trials[i].solvers
        ]
    specs = {s.label: s for t in trials for s in t.solvers}
    for label, spec in specs.items():
        members = [
            i
            for i, t in enumerate(trials)
            if isinstance(prepared[i], Prepared) and any(s.label == label for s in t.solvers)
        ]
        batch, device = [prepared[i] for i in members], trials[0].device
        if can_batch(spec) and len(batch) > 1:
            found = solve_and_score_batch(batch, spec, device)
        else:
            found = result_parts(batch, [solve(p, spec, device) for p in batch])
        yield [
            {**_row_base(trials[i], spec), **prepared[i].shared, **part}
            for i, part in zip(members, found)
        ]


def _row_base(trial: Trial, spec: SolverSpec) -> dict:
    """The setting and identity columns of ``trial``'s row of back-end ``spec``."""
    return {
        **trial.setting.columns(),
        "setting_id": trial.setting.setting_id,
        "seed": trial.seed,
        "row_id": trial.row_id(spec),
        "solver": spec.label,
        "backend": spec.backend,
        "options": json.dumps(spec.options, sort_keys=True),
    }


def prepare(trial: Trial) -> Prepared:
    """The trial's data set simulated and its problems built (raises where the setting fails)."""
    return _prepared(trial, simulate(trial.setting.simulation_spec(trial.seed)))


def prepare_all(trials: Sequence[Trial]) -> list[Prepared | str]:
    """:func:`prepare` of each trial, their data sets simulated together (:func:`simulate_many`:
    one batch of kinematics passes per step of requests for all of them, each data set its own
    exactly); in the place of a trial whose setting the simulator or the problem builder rejects,
    the reason."""
    specs, found = {}, {}
    for i, trial in enumerate(trials):
        try:
            specs[i] = trial.setting.simulation_spec(trial.seed)
        except Exception as exc:
            found[i] = exc
    found.update(zip(specs, simulate_many(list(specs.values()))))
    return prepare_simulated(trials, [found[i] for i in range(len(trials))])


def prepare_simulated(
    trials: Sequence[Trial], simulated: Sequence[SimulatedDataset | Exception]
) -> list[Prepared | str]:
    """The trials' problems built on their data sets (:func:`_prepared`), the passes they share
    made for all of them at once: the actual robots' on the touches for the bound, the prediction
    and the noise variance (:meth:`.metrics.Truth.many`), the nominal robots' tips on the touches
    for the plane groups (kept in each trial's :class:`.tips.Tips` for its scoring); in the place
    of a trial whose data set is an exception or whose problems cannot be built, the reason."""
    done = [i for i, ds in enumerate(simulated) if not isinstance(ds, Exception)]
    memos = {i: Tips() for i in done}
    try:
        TouchSet.carry_readings([simulated[i].touches for i in done])
        truths = dict(
            zip(
                done,
                metrics.Truth.many([(simulated[i].actual, simulated[i].touches) for i in done]),
            )
        )
        for i in done:
            memos[i].carry(simulated[i].touches.readings)
        prefetch_many([(memos[i], simulated[i].nominal, [simulated[i].touches.q]) for i in done])
    except (
        Exception
    ):  # a data set the shared passes cannot take: each trial makes its own, and fails alone
        truths, memos = {}, {}
    prepared = []
    for i, trial in enumerate(trials):
        try:
            if isinstance(simulated[i], Exception):
                raise simulated[i]
            prepared.append(_prepared(trial, simulated[i], truths.get(i), memos.get(i)))
        except (
            Exception
        ) as exc:  # a setting the simulator or the problem builder rejects fails its rows
            prepared.append(f"setting failed: {describe(exc)}")
    return prepared


def _prepared(
    trial: Trial, ds: SimulatedDataset, truth: metrics.Truth | None = None, tips: Tips | None = None
) -> Prepared:
    """The trial's problems and shared columns (``truth``: the pass at the truth on its touches,
    ``tips``: a memo holding the nominal robot's tips on them, where :func:`prepare_simulated`
    made them with its other trials')."""
    setting = trial.setting
    noise = ds.spec.noise_model()
    start = time.perf_counter()
    problem, full, report = identifiable_problem(
        ds.nominal,
        ds.planes,
        ds.touches,
        setting["formulation"],
        free=setting["free"],
        ridge=setting["ridge"] or None,
        noise=noise,
        tips=tips and tips(ds.nominal, ds.touches.q),
    )
    build_time = time.perf_counter() - start
    induced = ds.actual.parameters - ds.nominal.parameters
    names = ds.nominal.parameter_names
    true_normals = {k: n for k, (n, _) in ds.true_planes.items()}
    truth = truth or metrics.Truth(
        ds.actual, ds.touches
    )  # one pass at the truth for the bound and the prediction
    variance = metrics.touch_noise_variance(
        ds.actual, ds.touches, metrics.true_normals_of(ds.touches, true_normals), noise, truth.Jq
    )  # of the touches both problems hold
    crb = metrics.cramer_rao_trace(
        full, ds.actual, ds.touches, ds.planes, true_normals, noise, variance, truth
    )
    predicted = (
        metrics.predicted_trace(problem, full, ds.actual, true_normals, noise, variance, truth)
        if problem.formulation in metrics.AFFINE_IN_TIPS
        else float("nan")
    )
    shared = {
        "build_time": build_time,
        "n_touches": len(ds.touches),
        "n_unknowns": problem.n_unknowns,
        "n_free": problem.n_params,
        "free_set": " ".join(problem.free_names),
        "unidentifiable": "; ".join(report.unidentifiable),
        "crb_trace": crb,
        "predicted_trace": predicted,
        "induced": json.dumps(dict(zip(names, induced.tolist()))),
        "induced_free": json.dumps(
            dict(
                zip(names, metrics.induced_in_free_set(full, induced, problem.free_names).tolist())
            )
        ),
    }
    return Prepared(ds, problem, full, shared, tips or Tips())


def solve(prepared: Prepared, spec: SolverSpec, device: str | None = None) -> Result | dict:
    """The back-end's result on the trial's problem, or the row part of its skip or failure."""
    reason = spec.not_installed_reason()
    try:
        solver = spec.make(device)
        reason = reason or solver.unsupported_reason(prepared.problem)
        if reason:
            return {"status": SKIPPED, "message": reason}
        return solver.solve(prepared.problem)
    except UnsupportedProblemError as exc:
        return {"status": SKIPPED, "message": str(exc)}
    except Exception as exc:  # a back-end that raises is a failed row, not a crashed run
        return {"status": FAILED, "message": describe(exc)}


def solve_and_score(prepared: Prepared, spec: SolverSpec, device: str | None = None) -> dict:
    return result_parts([prepared], [solve(prepared, spec, device)])[0]


def solve_and_score_batch(
    batch: Sequence[Prepared], spec: SolverSpec, device: str | None = None
) -> list[dict]:
    """:func:`solve_and_score` of each member, solved by the back-end's ``solve_batch``, one call
    per problem shape.  Where that cannot start or raises, its members are solved one by one, so
    each failure is the row it would be unbatched."""

    def one_by_one(members):
        return [solve_and_score(batch[k], spec, device) for k in members]

    if spec.not_installed_reason():
        return one_by_one(range(len(batch)))
    try:
        solver = spec.make(device)
    except Exception:
        return one_by_one(range(len(batch)))
    parts: list[dict | None] = [None] * len(batch)
    shapes: dict[tuple, list[int]] = {}
    for k, p in enumerate(batch):
        if solver.unsupported_reason(p.problem):
            parts[k] = solve_and_score(p, spec, device)
        else:
            shapes.setdefault(
                (p.problem.formulation, tuple(p.problem.unknown_names), p.problem.n_residuals), []
            ).append(k)
    for members in shapes.values():
        try:
            results = solver.solve_batch([batch[k].problem for k in members])
        except (
            Exception
        ) as exc:  # the batch path's failure must not hide: each row says it was solved alone
            note = f"batch solve failed ({type(exc).__name__}: {one_line(exc)}), solved alone: "
            found = [{**part, "message": note + part["message"]} for part in one_by_one(members)]
        else:
            found = result_parts([batch[k] for k in members], results)
        for k, part in zip(members, found):
            parts[k] = part
    return parts


def result_parts(batch: Sequence[Prepared], results: Sequence[Result | dict]) -> list[dict]:
    """The result columns of each member's row (a skip's or failure's part as it is), the finite
    results scored together (:func:`score_many`)."""
    rows = [
        result
        if isinstance(result, dict)
        else {
            "status": result.status.value,
            "message": one_line(result.message),
            "iterations": result.iterations,
            "setup_time": result.setup_time,
            "solve_time": result.solve_time,
            "cost": result.cost,
        }
        for result in results
    ]
    finite = [
        k
        for k, result in enumerate(results)
        if not isinstance(result, dict) and np.all(np.isfinite(result.x))
    ]
    with np.errstate(all="ignore"):  # a collapsed or diverged result scores as garbage, quietly
        try:
            scores = score_many([batch[k] for k in finite], [results[k] for k in finite])
        except (
            Exception
        ):  # some result too broken to score: each alone, so the others keep their scores
            scores = [_score_alone(batch[k], results[k]) for k in finite]
    for k, found in zip(finite, scores):
        if isinstance(found, Exception):  # nor may it crash the run
            rows[k]["message"] = f"{rows[k]['message']}; not scored: {describe(found)}"
        else:
            rows[k].update(found)
    return rows


def _score_alone(prepared: Prepared, result: Result) -> dict | Exception:
    try:
        return score(prepared, result)
    except Exception as exc:
        return exc


def score(prepared: Prepared, result: Result) -> dict:
    """Every metric of one back-end's result (the same functions for every back-end)."""
    return score_many([prepared], [result])[0]


def score_many(batch: Sequence[Prepared], results: Sequence[Result]) -> list[dict]:
    """:func:`score` of each (trial, result), their kinematics passes shared: each trial's actual
    and nominal robots' tips once for all its back-ends, the estimates' tips and alignments of all
    the results together (the same numbers as alone, :mod:`.tips`), and the metrics' reductions
    over the rows of one layout stacked (:mod:`.stacked`, the same numbers as :func:`_scores`)."""
    for p in batch:
        p.tips.carry(p.dataset.touches.readings)  # computed when its problems were built
    readings_of_all(
        [(p.tips, [p.dataset.test_q, p.dataset.align_q, p.dataset.test_touches.q]) for p in batch]
    )
    prefetch_many(
        [
            entry
            for p in batch
            for entry in (
                (
                    p.tips,
                    p.dataset.actual,
                    [p.dataset.test_q, p.dataset.align_q, p.dataset.touches.q],
                ),
                (p.tips, p.dataset.nominal, [p.dataset.touches.q, p.dataset.test_touches.q]),
            )
        ]
    )
    memos = [Tips(p.tips) for p in batch]
    prefetch_many(
        [
            (memo, r.robot, [p.dataset.touches.q, p.dataset.test_touches.q, p.dataset.test_q])
            for memo, p, r in zip(memos, batch, results)
        ]
    )
    aligned = aligned_tips_many(
        [
            (p.problem_all, r.robot, p.dataset.actual, p.dataset.align_q, p.dataset.test_q)
            for p, r in zip(batch, results)
        ],
        memos,
    )
    found: list[dict | None] = [None] * len(batch)
    layouts: dict[tuple, list[int]] = {}
    for k, p in enumerate(batch):
        key = stacked.layout(p)
        if key is None:  # a plane's normal fitted per row: each metric's own function
            found[k] = _scores(p, results[k], memos[k], aligned[k])
        else:
            layouts.setdefault(key, []).append(k)
    for members in layouts.values():
        parts = stacked.scores(
            *([seq[k] for k in members] for seq in (batch, results, memos, aligned))
        )
        for k, part in zip(members, parts):
            found[k] = part
    return found


def _scores(prepared: Prepared, result: Result, tips: Tips, aligned: np.ndarray) -> dict:
    """Every metric of one row, each by its own function of :mod:`.metrics`."""
    ds, problem, full = prepared.dataset, prepared.problem, prepared.problem_all
    est = result.robot
    reference = metrics.reference_planes(est, ds.touches, ds.planes, tips)
    heldout_before = metrics.heldout_deviation(ds.nominal, ds.test_touches, reference, tips)
    heldout_after = metrics.heldout_deviation(est, ds.test_touches, reference, tips)
    return {
        **metrics.identifiable_parameter_error(full, est, ds.actual, tips),
        "position_rms": metrics.identifiable_position_rms(
            full, est, ds.actual, ds.test_q, tips=tips, aligned=aligned
        ),
        "position_rms_raw": metrics.rms(metrics.position_errors(est, ds.actual, ds.test_q, tips)),
        "position_rms_translation_removed": metrics.translation_removed_rms(
            est, ds.actual, ds.test_q, ds.align_q, tips
        ),
        "scale_error": metrics.length_scale_error(est, ds.actual, ds.test_q, tips),
        "length_ratio": problem.length_ratio(result.x),
        "cal_rms_before": metrics.rms(
            metrics.plane_deviations(ds.nominal, ds.touches, reference, tips)
        ),
        "cal_rms_after": metrics.rms(metrics.plane_deviations(est, ds.touches, reference, tips)),
        "heldout_rms_before": heldout_before[0],
        "heldout_max_before": heldout_before[1],
        "heldout_rms_after": heldout_after[0],
        "heldout_max_after": heldout_after[1],
        **metrics.table3_statistics(ds.nominal, est, ds.test_touches, reference, tips),
        "identified": json.dumps(
            {k: float(v) for k, v in problem.parameter_errors(result.x).items()}
        ),
    }


def describe(exc: BaseException) -> str:
    return one_line(f"{type(exc).__name__}: {exc}")
