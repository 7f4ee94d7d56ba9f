"""Scale: batched trials, Dask clusters and the device option of ``planecal run`` give the rows
of a serial, one-by-one run; resume works across all of them."""

import csv
import json
import sys
from pathlib import Path

import pytest

from planecal import cli
from planecal.experiments import engines, runner, runs
from planecal.experiments.config import load_config
from planecal.solvers.hopfield import Hopfield

CONFIG = """
name = "scale"
touches_per_plane = 8
test_touches_per_plane = 3
test_configurations = 20
formulation = "aligned-difference"
seeds = {seeds}
[solvers.lm]
[solvers.hopfield]
outer_iterations = 30
[sweep]
noise.encoder = [0.0, 1e-5]
[report]
tables = ["accuracy"]
"""
LM_ONLY = CONFIG.replace("[solvers.hopfield]\nouter_iterations = 30\n", "")
TIMING = {"build_time", "setup_time", "solve_time"}


def write_config(directory: Path, seeds: int = 3, text: str = CONFIG) -> Path:
    path = directory / f"scale_{seeds}.toml"
    path.write_text(text.format(seeds=seeds))
    return path


def run(config, out, *extra) -> int:
    return cli.main(["run", str(config), "--out", str(out), "--no-progress", *extra])


def read_rows(out) -> dict[str, dict]:
    with open(Path(out) / "runs.csv", newline="") as handle:
        return {r["row_id"]: r for r in csv.DictReader(handle)}


def assert_same_rows(rows: dict, expected: dict) -> None:
    """The same row ids, statuses and texts; numbers (but timings) equal within solver rounding."""
    assert sorted(rows) == sorted(expected)
    for row_id, want in expected.items():
        got = rows[row_id]
        assert got["status"] == want["status"] and want["status"] == "converged", (
            got["message"],
            want["message"],
        )
        for column in runs.NUMERIC_COLUMNS:
            if column in TIMING or want[column] == "":
                assert (got[column] == "") == (want[column] == ""), column
                continue
            assert float(got[column]) == pytest.approx(
                float(want[column]), rel=1e-6, abs=1e-9, nan_ok=True
            ), column
        for column in set(runs.TEXT_COLUMNS) - {"identified"}:
            assert got[column] == want[column], column
        identified, wanted = json.loads(got["identified"]), json.loads(want["identified"])
        assert identified.keys() == wanted.keys()
        assert list(identified.values()) == pytest.approx(list(wanted.values()), rel=1e-6, abs=1e-9)


@pytest.fixture
def batch_sizes(monkeypatch) -> list[int]:
    """The size of every Hopfield.solve_batch call made in this process."""
    sizes, real = [], Hopfield.solve_batch

    def spy(self, problems):
        sizes.append(len(problems))
        return real(self, problems)

    monkeypatch.setattr(Hopfield, "solve_batch", spy)
    return sizes


@pytest.fixture(scope="module")
def one_by_one(tmp_path_factory):
    """2 settings x 3 seeds x (lm, hopfield), serial and unbatched: the reference rows."""
    tmp = tmp_path_factory.mktemp("one_by_one")
    assert run(write_config(tmp), tmp / "out", "--batch-size", "1") == 0
    rows = read_rows(tmp / "out")
    assert len(rows) == 12
    return rows


def test_batched_hopfield_rows_equal_one_by_one(tmp_path, one_by_one, batch_sizes):
    import torch

    threads = torch.get_num_threads()
    assert run(write_config(tmp_path), tmp_path / "out") == 0
    assert batch_sizes == [3, 3]  # one call per setting, all its seeds
    assert torch.get_num_threads() == threads  # restored
    rows = read_rows(tmp_path / "out")
    assert_same_rows(rows, one_by_one)
    hopfield = [r for r in rows.values() if r["solver"] == "hopfield"]
    assert all(float(r["solve_time"]) > 0 for r in hopfield)


def test_resumed_batch_solves_only_the_missing_seeds(tmp_path, one_by_one, batch_sizes):
    out = tmp_path / "out"
    assert run(write_config(tmp_path, seeds=1), out) == 0
    assert batch_sizes == []  # a single seed per setting is solved alone
    first = (out / "runs.csv").read_text()
    assert run(write_config(tmp_path, seeds=3), out) == 0
    assert batch_sizes == [2, 2]
    assert (out / "runs.csv").read_text().startswith(first)  # done rows kept, not re-run
    assert_same_rows(read_rows(out), one_by_one)
    assert run(write_config(tmp_path, seeds=3), out) == 0  # all done: nothing runs
    assert batch_sizes == [2, 2] and len(read_rows(out)) == 12


def test_a_failing_batch_is_solved_one_by_one(tmp_path, one_by_one, monkeypatch):
    def broken(self, problems):
        raise RuntimeError("batch kernel failed")

    monkeypatch.setattr(Hopfield, "solve_batch", broken)
    assert run(write_config(tmp_path, seeds=2), tmp_path / "out") == 0
    rows = read_rows(tmp_path / "out")
    note = "batch solve failed (RuntimeError: batch kernel failed), solved alone: "
    for row in rows.values():
        if row["solver"] == "hopfield":
            assert row["message"].startswith(note)
            row["message"] = row["message"][len(note) :]
    assert_same_rows(rows, {k: v for k, v in one_by_one.items() if v["seed"] in ("0", "1")})


def test_plan_tasks_batches_per_setting_and_feeds_every_worker(tmp_path):
    trials = load_config(write_config(tmp_path, seeds=5)).trials()
    sizes = lambda tasks: [len(t) for t in tasks]  # noqa: E731
    assert sizes(runner.plan_tasks(trials, 1)) == [5, 5]
    tasks = runner.plan_tasks(trials, 4)
    assert sizes(tasks) == [2, 3, 2, 3]
    assert all(len({t.setting.setting_id for t in task}) == 1 for task in tasks)
    assert [t.seed for task in tasks for t in task] == [t.seed for t in trials]
    assert sizes(runner.plan_tasks(trials, 1, batch_size=2)) == [1, 2, 2, 1, 2, 2]
    assert sizes(runner.plan_tasks(trials, 1, batch_size=1)) == [1] * 10
    lm_only = load_config(write_config(tmp_path, text=LM_ONLY)).trials()
    assert sizes(runner.plan_tasks(lm_only, 1)) == [
        3,
        3,
    ]  # nothing batches: still simulated per setting
    assert sizes(runner.plan_tasks(lm_only, 4)) == [1, 2, 1, 2]


def test_dask_local_cluster_gives_the_serial_rows(tmp_path, one_by_one, capsys):
    """Worker processes of their own (lm only: a worker's import of torch would be most of the
    test; the batched hopfield rows on a cluster are those of the existing scheduler's test)."""
    pytest.importorskip("distributed")
    config = write_config(tmp_path, text=LM_ONLY)
    assert run(config, tmp_path / "out", "--scheduler", "local", "--jobs", "2") == 0
    assert "on a LocalCluster at tcp://127.0.0.1:" in capsys.readouterr().out
    lm = {k: v for k, v in one_by_one.items() if v["solver"] == "lm"}
    assert len(lm) == 6  # 2 settings x 3 seeds
    assert_same_rows(read_rows(tmp_path / "out"), lm)


def test_existing_dask_scheduler_resumes_a_partial_run(tmp_path, one_by_one, batch_sizes):
    """Threads of this process as the cluster's workers: the spy sees each batch, one per task."""
    distributed = pytest.importorskip("distributed")

    out = tmp_path / "out"
    assert run(write_config(tmp_path, seeds=1), out) == 0
    first = (out / "runs.csv").read_text()
    loopback = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=False,
        host="127.0.0.1",
        protocol="tcp",
        scheduler_kwargs=loopback,
    ) as cluster:
        assert run(write_config(tmp_path), out, "--scheduler", cluster.scheduler_address) == 0
        assert batch_sizes == [2, 2]  # per setting, only the two missing seeds
        assert (
            run(
                write_config(tmp_path), out, "--scheduler", cluster.scheduler_address, "--jobs", "2"
            )
            == 2
        )
        with distributed.Client(
            cluster.scheduler_address
        ) as client:  # an existing cluster's pre-flight check
            assert engines.workers_missing(client, "planecal.experiments.runner") == []
            assert len(engines.workers_missing(client, "planecal.experiments.no_such_module")) == 2
            assert len(engines.workers_missing(client, "no_such_package_planecal.runner")) == 2
    assert (out / "runs.csv").read_text().startswith(first)
    assert_same_rows(read_rows(out), one_by_one)


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_scheduler_without_dask_names_the_fix(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert run(write_config(tmp_path), tmp_path / "out", "--scheduler", "local") == 2
    assert 'pip install -e ".[dask]"' in one_line_error(capsys)
    assert not (tmp_path / "out" / "runs.csv").exists()


def test_device_errors_are_one_line(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    config = write_config(tmp_path)
    assert run(config, tmp_path / "out", "--device", "gpu") == 2
    assert "--device must be cpu, cuda or cuda:N" in one_line_error(capsys)
    lm_only = write_config(tmp_path, seeds=2, text=LM_ONLY)
    assert run(lm_only, tmp_path / "out", "--device", "cuda") == 2
    assert "--device applies to hopfield" in one_line_error(capsys)
    if torch.cuda.is_available():
        return
    assert run(config, tmp_path / "out", "--device", "cuda") == 2
    err = one_line_error(capsys)
    assert "--device cuda" in err and "sees no CUDA device" in err and "leave --device out" in err
    assert not (tmp_path / "out" / "runs.csv").exists()
