"""A task's rows are scored together (one batch of kinematics passes, the alignments in step):
every score is the one the row gets scored alone, bit for bit, whatever else is in the batch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planecal.experiments import alignment, trials
from planecal.experiments.config import load_config
from planecal.experiments.runs import SKIPPED
from planecal.models.tips import Tips

CONFIG = """
name = "scoring"
robot = "{robot}"
touches_per_plane = 8
test_touches_per_plane = 3
test_configurations = 20
formulation = "{formulation}"
seeds = 3
[solvers.lm]
"""


def prepared_and_results(tmp_path, robot="puma560-paper", formulation="aligned-difference"):
    path = tmp_path / f"{robot}-{formulation}.toml"
    path.write_text(CONFIG.format(robot=robot, formulation=formulation))
    plan = load_config(path).trials()
    prepared = trials.prepare_all(plan)
    return prepared, [trials.solve(p, plan[0].solvers[0]) for p in prepared]


def test_rows_scored_together_are_the_rows_scored_alone(tmp_path):
    prepared, results = prepared_and_results(tmp_path)
    broken = results[1].robot.with_parameters(np.full_like(results[1].robot.parameters, np.nan))
    results[1] = dataclasses.replace(
        results[1], robot=broken
    )  # finite x, a robot no pass can score
    batch = prepared + prepared[:1]
    found = results + [{"status": SKIPPED, "message": "not this one"}]
    alone = [trials.result_parts([p], [r])[0] for p, r in zip(batch, found)]
    together = trials.result_parts(batch, found)
    assert [repr(row) for row in together] == [repr(row) for row in alone]
    assert "not scored: LinAlgError" in together[1]["message"] and "position_rms" not in together[1]
    assert np.isfinite(together[0]["position_rms"]) and together[3] == found[3]


def test_alignments_of_robots_of_different_structures_run_apart_with_the_same_numbers(tmp_path):
    cases = []
    for robot, formulation in (("puma560-paper", "aligned-difference"), ("ur5", "point-to-plane")):
        prepared, results = prepared_and_results(tmp_path, robot, formulation)
        cases += [
            (p.problem_all, r.robot, p.dataset.actual, p.dataset.align_q, p.dataset.test_q)
            for p, r in zip(prepared, results)
        ]
    together = alignment.aligned_tips_many(cases)
    for case, tips in zip(cases, together):
        assert np.array_equal(tips, alignment.aligned_tips(*case))


GAUGE_PLANES = """
planes = [
    {label = "X", normal = [1, 0, 0], offset = 500.0},
    {label = "Y", normal = [0, 1, 0], offset = 500.0},
    {label = "Z", normal = [0, 0, 1], offset = 0.0},
    {label = "Z2", normal = [0, 0, 1], offset = 200.0},
]
gauges = [{first = "Z", second = "Z2", distance = 200.0}]
"""


@pytest.mark.parametrize(
    "formulation, planes, test_touches",
    [
        ("aligned-difference", "", 12),
        ("point-to-plane", GAUGE_PLANES, 12),
        ("aligned-difference", "", 0),
    ],
)
def test_stacked_scores_are_each_metrics_own_bits(tmp_path, formulation, planes, test_touches):
    """The metrics reduced over a task's rows stacked give every row the numbers each metric of
    :mod:`planecal.experiments.metrics` gives it alone (with a gauge the scale is observable, so
    the parameter error takes no scale correction; no test touches: NaN where Table 3 has none;
    12 test touches a plane: sums of 8 or more terms, whose order numpy changes where a row is not
    contiguous)."""
    path = tmp_path / "stacked.toml"
    text = CONFIG.format(robot="puma560-paper", formulation=formulation)
    path.write_text(
        text.replace(
            "test_touches_per_plane = 3\n", f"test_touches_per_plane = {test_touches}\n"
        ).replace("[solvers.lm]", planes + "[solvers.lm]")
    )
    plan = load_config(path).trials()
    prepared = trials.prepare_all(plan)
    results = [trials.solve(p, plan[0].solvers[0]) for p in prepared]
    together = trials.score_many(prepared, results)
    memos = [Tips(p.tips) for p in prepared]
    aligned = alignment.aligned_tips_many(
        [
            (p.problem_all, r.robot, p.dataset.actual, p.dataset.align_q, p.dataset.test_q)
            for p, r in zip(prepared, results)
        ],
        memos,
    )
    for p, r, memo, tips, row in zip(prepared, results, memos, aligned, together):
        own = trials._scores(p, r, memo, tips)  # each metric's own function
        assert list(own) == list(row)  # the columns in the same order
        assert [
            k for k in own if not (own[k] == row[k] or (own[k] != own[k] and row[k] != row[k]))
        ] == []
    assert np.isnan(together[0]["after_avg_dx"]) == (test_touches == 0)
    assert all(np.isfinite(row["position_rms"]) for row in together)


def test_trials_prepared_together_have_the_columns_each_gets_alone(tmp_path):
    """The actual robots' passes at the truth run once for a task's trials (robots of two
    structures here, and a data set the simulator rejected): every shared column, the bound and
    the prediction among them, is the one the trial gets prepared alone."""
    plan = []
    for robot, formulation in (("puma560-paper", "aligned-difference"), ("ur5", "point-to-plane")):
        path = tmp_path / f"{robot}.toml"
        path.write_text(CONFIG.format(robot=robot, formulation=formulation))
        plan += load_config(path).trials()[:2]
    datasets = [trials.prepare(t).dataset for t in plan]
    together = trials.prepare_simulated(plan, datasets[:3] + [ValueError("no touches")])
    for t, ds, found in zip(plan[:3], datasets, together):
        alone = trials._prepared(t, ds).shared
        assert {k: v for k, v in found.shared.items() if k != "build_time"} == {
            k: v for k, v in alone.items() if k != "build_time"
        }
    assert together[3] == "setting failed: ValueError: no touches"
