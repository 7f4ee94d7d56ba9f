"""``planecal run`` under faults: rows saved as they complete, a SIGKILLed run's pool workers
exit with it and a re-run resumes, one run at a time per output directory, one reader of
runs.csv, a full disk without a torn row, and a config name that cannot leave ``runs/``."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from planecal import cli
from planecal.experiments import trials
from planecal.experiments.config import load_config
from planecal.experiments.runs import COLUMNS, RunsFile
from planecal.models.errors import InputError

CONFIG = """
name = "{name}"
touches_per_plane = 8
test_touches_per_plane = 3
test_configurations = 20
formulation = "aligned-difference"
seeds = {seeds}
[solvers.lm]
[solvers.lstsq]
[report]
tables = ["accuracy"]
"""


def write_config(folder: Path, seeds: int, name: str = "safety") -> Path:
    path = folder / "safety.toml"
    path.write_text(CONFIG.format(name=name, seeds=seeds))
    return path


def run(config, *extra) -> int:
    return cli.main(["run", str(config), "--no-progress", *map(str, extra)])


def start_run(config, out, *engine, **popen) -> subprocess.Popen:
    """``planecal run CONFIG --out OUT --no-progress ENGINE...`` in a process of its own, its
    output discarded and its errors piped (``popen``: more of Popen's options)."""
    command = [sys.executable, "-m", "planecal.cli", "run", str(config), "--out", str(out)]
    return subprocess.Popen(
        [*command, "--no-progress", *engine],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        **popen,
    )


def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        try:
            if (
                entry.name.isdigit()
                and int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid
            ):
                found.append(int(entry.name))
        except (OSError, IndexError, ValueError):
            continue
    return found


PR_SET_CHILD_SUBREAPER = 36  # Linux's prctl option: orphaned descendants become our children


@contextlib.contextmanager
def subreaper():
    """This process adopts the orphans of the processes it starts (and can wait for them)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.skip(f"prctl(PR_SET_CHILD_SUBREAPER): {os.strerror(ctypes.get_errno())}")
    try:
        yield
    finally:
        libc.prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def ended_by(pids: list[int], patience: float = 60.0) -> dict[int, str]:
    """How each of ``pids`` (this process's children) ended: ``signal N`` or ``exit N``; those
    still running after ``patience`` seconds (a hang, not a slow machine) as ``running``."""
    ended, deadline = {}, time.monotonic() + patience
    while len(ended) < len(pids) and time.monotonic() < deadline:
        for pid in set(pids) - set(ended):
            try:
                done, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:  # reaped by its own parent before the kill
                ended[pid] = "not a child of this process"
                continue
            if done:
                ended[pid] = (
                    f"signal {os.WTERMSIG(status)}"
                    if os.WIFSIGNALED(status)
                    else f"exit {os.WEXITSTATUS(status)}"
                )
        time.sleep(0.01)
    return {pid: ended.get(pid, "running") for pid in pids}


def test_a_batch_gives_its_rows_back_end_by_back_end(tmp_path):
    config = load_config(write_config(tmp_path, seeds=3))
    parts = list(trials.batch_parts(tuple(config.trials())))
    assert [len(p) for p in parts] == [
        3,
        3,
    ]  # each back-end's rows of the batch, solved one by one, scored together
    assert [r["solver"] for p in parts for r in p] == ["lm"] * 3 + ["lstsq"] * 3


@pytest.mark.skipif(
    not Path("/proc/self/stat").exists(), reason="reads the process table from /proc"
)
def test_sigkill_of_a_parallel_run_ends_its_workers_and_a_rerun_resumes(tmp_path):
    # enough rows that the kill is mid-run: each of the pool's four tasks takes several seeds'
    # rows, and the kill comes within a poll of the first
    seeds = 30
    config, out, rows = write_config(tmp_path, seeds=seeds), tmp_path / "out", 2 * seeds
    store = RunsFile(out / "runs.csv")
    proc = start_run(config, out, "--jobs", "2")
    deadline = time.monotonic() + 120
    while len(store.rows()) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = children_of(proc.pid)
    with subreaper():
        proc.kill()
        proc.wait()
        ended = ended_by(workers)  # orphaned by the kill, they are this process's children
    kept = (out / "runs.csv").read_text().splitlines()
    assert 2 <= len(store.rows()) < rows, (
        proc.stderr.read()
    )  # killed mid-run, its finished rows saved
    assert workers
    assert set(ended.values()) == {f"signal {signal.SIGKILL}"}, (
        "pool workers outlived the run that started them",
        ended,
    )  # killed by the kernel with it
    assert run(config, "--out", out) == 0
    assert len(store.rows()) == rows and len({r["row_id"] for r in store.rows()}) == rows
    assert (out / "runs.csv").read_text().splitlines()[: len(kept) - 1] == kept[
        :-1
    ]  # finished rows not re-run


def test_a_second_run_into_the_same_directory_is_refused(tmp_path, capsys):
    config, out = write_config(tmp_path, seeds=1), tmp_path / "out"
    with RunsFile(out / "runs.csv").exclusive():
        assert run(config, "--out", out) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "another planecal run is writing into this directory" in err
    assert not (out / "runs.csv").exists()


def test_every_reader_skips_a_short_row_and_counts_a_row_once(tmp_path):
    store = RunsFile(tmp_path / "runs.csv")
    whole = {column: "" for column in COLUMNS} | {
        "row_id": "a",
        "seed": "0",
        "status": "converged",
        "cost": "1.5",
    }
    store.append([whole, whole | {"row_id": "b", "cost": "2"}, whole | {"cost": "9"}])
    with open(store.path, "a") as handle:
        handle.write("variant,robot\n")  # short: a crash mid-row of an older version
    assert store.row_ids() == {"a", "b"} and [r["row_id"] for r in store.rows()] == ["a", "b"]
    frame = store.frame()
    assert list(frame["row_id"]) == ["a", "b"] and list(frame["cost"]) == [1.5, 2.0]


def test_a_full_disk_leaves_no_torn_row(tmp_path, monkeypatch):
    store = RunsFile(tmp_path / "runs.csv")
    row = {column: "" for column in COLUMNS} | {"row_id": "a", "status": "converged"}
    store.append([row])
    before = store.path.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(
        InputError, match=r"runs\.csv: cannot append rows \(No space left on device\)"
    ):
        store.append([row | {"row_id": "b"}])
    assert store.path.read_bytes() == before


def test_a_config_name_is_a_safe_directory_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path, seeds=1, name="../../outside me")
    assert run(config) == 0
    assert (tmp_path / "runs" / "outside_me" / "runs.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs", "safety.toml"]
    assert run(config, "--out", "") == 2 and "field '--out': is empty" in capsys.readouterr().err


def test_tls_options_build_dask_security_and_are_checked(tmp_path):
    pytest.importorskip("distributed")
    from planecal.experiments.engines import dask_security

    for name in ("ca.pem", "client.pem"):
        (tmp_path / name).write_text("")
    ca, cert = str(tmp_path / "ca.pem"), str(tmp_path / "client.pem")
    assert dask_security("tcp://host:8786", None, None, None) is None
    security = dask_security("tls://host:8786", ca, cert, None)
    assert (
        security.require_encryption
        and security.tls_ca_file == ca
        and security.tls_client_cert == cert
    )
    for args, message in (
        (("tls://host:8786", None, None, None), "needs `ca_file`"),
        (("tcp://host:8786", ca, cert, None), "secure a tls:// scheduler"),
        (("tls://host:8786", ca, None, None), "'cert': is needed"),
        (("tls://host:8786", ca, str(tmp_path / "no.pem"), None), "no such file"),
    ):
        with pytest.raises(InputError, match=message):
            dask_security(*args)


@pytest.mark.parametrize(
    "engine", [["--jobs", "2"], ["--scheduler", "local", "--jobs", "2"]], ids=["pool", "dask"]
)
def test_ctrl_c_of_a_parallel_run_is_one_quiet_line(tmp_path, engine):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it: the pool's workers or
    the cluster's processes must not each print a traceback, nor keep the run going."""
    if "--scheduler" in engine:
        pytest.importorskip("distributed")
    # many tasks, so the interrupt finds some still queued (a run of 400 seeds hung there once);
    # the interrupt ends the run early, so more seeds cost nothing
    config, out = write_config(tmp_path, seeds=400), tmp_path / "out"
    store = RunsFile(out / "runs.csv")
    # SIGINT as a terminal leaves it (a test run in the background of a shell inherits it ignored)
    proc = start_run(
        config,
        out,
        *engine,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while len(store.rows()) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err == "planecal run: interrupted\n", err


def test_the_row_writer_saves_every_row_and_raises_a_failed_append(tmp_path, monkeypatch):
    from planecal.experiments.runs import RowWriter

    store = RunsFile(tmp_path / "runs.csv")
    row = {column: "" for column in COLUMNS} | {"status": "converged"}
    with RowWriter(store) as writer:
        for k in range(20):
            writer.put([row | {"row_id": f"r{k}"}])
    assert [r["row_id"] for r in store.rows()] == [f"r{k}" for k in range(20)]

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(InputError, match="No space left on device"):
        with RowWriter(store) as writer:
            writer.put([row | {"row_id": "lost"}])
    assert len(store.rows()) == 20


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers are forked on Linux only")
def test_a_process_pool_forks_its_workers_for_cpu_trials_and_spawns_them_for_cuda(
    tmp_path, monkeypatch
):
    """On Linux, --jobs N forks N workers for CPU trials: they start with this process's modules
    (here a patched task runner, which a spawned worker would not have) and run BLAS on one
    thread whatever this process's BLAS has; every row comes back once, computed in the workers.
    CUDA trials get spawned workers."""
    from planecal.experiments import engines, runner
    from planecal.models.numerics import _blas_pools

    def blas_threads() -> int:
        return max((pool.num_threads for pool in _blas_pools().lib_controllers), default=1)

    tasks = runner.plan_tasks(
        tuple(load_config(write_config(tmp_path, seeds=4)).trials()), 2, batch_size=1
    )
    real = engines.task_parts
    monkeypatch.setattr(
        engines,
        "task_parts",
        lambda task: (
            [row | {"pid": os.getpid(), "blas_threads": blas_threads()} for row in part]
            for part in real(task)
        ),
    )
    with _blas_pools().limit(limits=2):  # as a run's BLAS on a machine of two cores or more
        rows = [row for part in engines._pool_results(tasks, 2) for row in part]
    assert {r["pid"] for r in rows} and os.getpid() not in {r["pid"] for r in rows}
    assert {r["blas_threads"] for r in rows} == {1}
    assert sorted(r["row_id"] for r in rows) == sorted(
        r["row_id"] for t in tasks for p in real(t) for r in p
    )
    assert engines._start_method(tasks) == "fork"
    assert (
        engines._start_method([tuple(replace(t, device="cuda") for t in tasks[0])] + tasks[1:])
        == "spawn"
    )


def descendants(pid: int) -> list[int]:
    """The processes ``pid`` started and theirs (psutil where installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        found, frontier = [], [pid]
        while frontier:
            children = children_of(frontier.pop())
            found += children
            frontier += children
        return found
    return [child.pid for child in psutil.Process(pid).children(recursive=True)]


@pytest.mark.skipif(
    not Path("/proc/self/stat").exists(), reason="reads the process table from /proc"
)
def test_every_process_of_a_sigkilled_parallel_run_is_killed_with_it(tmp_path):
    """``kill -9`` of a ``--jobs 2`` run mid-sweep: the kernel kills its pool workers and its
    figure process with it (their parent-death signal, SIGKILL), not the workers' own watch of
    their parent (which polls, then exits with status 1) and not left computing for nobody."""
    config, out = write_config(tmp_path, seeds=60), tmp_path / "out"
    config.write_text(config.read_text() + 'figures = ["accuracy_by_setting"]\n')
    store = RunsFile(out / "runs.csv")
    proc = start_run(config, out, "--jobs", "2")
    with subreaper():
        deadline = time.monotonic() + 120
        while len(store.rows()) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        started = descendants(proc.pid)
        proc.kill()
        proc.wait()
        assert proc.returncode == -signal.SIGKILL, proc.stderr.read()
        assert len(started) >= 3, started  # two pool workers and the figure process
        ended = ended_by(started)  # orphaned by the kill, they are this process's children
    assert set(ended.values()) == {f"signal {signal.SIGKILL}"}, ended


def test_an_output_directory_that_is_the_config_or_a_file_is_refused(tmp_path, capsys):
    config = write_config(tmp_path, seeds=1)
    before = config.read_bytes()
    (tmp_path / "runs.csv").write_text(config.read_text())  # a config under an output's name
    for out, message in (
        (config, f"field '--out': {config} exists and is not a directory"),
        (config / "sub", f"field '--out': {config} exists and is not a directory"),
    ):
        assert run(config, "--out", out) == 2
        err = capsys.readouterr().err
        assert err == f"planecal run: error: {message}\n"
    assert run(tmp_path / "runs.csv", "--out", tmp_path) == 2
    assert capsys.readouterr().err == (
        f"planecal run: error: field '--out': is the config file {tmp_path / 'runs.csv'}: writing "
        "there would overwrite the input; choose another path\n"
    )
    assert config.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.csv", "safety.toml"]


@pytest.mark.parametrize(
    "line, message",
    [
        (
            "touches_per_plane = 1000000000",
            "field 'touches_per_plane': 1000000000 touches and 3 held-out touches per plane",
        ),
        (
            "test_touches_per_plane = 99999",
            "field 'test_touches_per_plane': 8 touches and 99999 held-out touches per plane",
        ),
        (
            "test_configurations = 1000000000",
            "field 'test_configurations': must be at most 100000, got 1000000000",
        ),
        ("angle_error = 4.0", "field 'angle_error': must be <= 3.14159, got 4.0"),
        ("noise.encoder = 0.5", "field 'noise.encoder': must be <= 0.1, got 0.5"),
    ],
)
def test_a_config_past_the_simulators_bounds_is_refused_when_loaded(tmp_path, line, message):
    """Sizes and errors the simulator refuses are refused with the config's file and key before
    any trial runs (a billion touches per plane failed every trial and then the tables)."""
    config = write_config(tmp_path, seeds=1)
    text = config.read_text()
    key = line.split(" = ")[0]
    kept = [x for x in text.splitlines() if not x.startswith(f"{key} =")]
    config.write_text("\n".join([*kept[:2], line, *kept[2:]]) + "\n")
    with pytest.raises(InputError) as refused:
        load_config(config)
    assert str(refused.value).startswith(f"{config}, {message}")


def test_a_config_whose_every_trial_fails_gets_its_tables_and_says_why(tmp_path, capsys):
    """A plane out of reach fails every trial's simulation: every table is still written (no
    TypeError of a row without an induced error), and the summary quotes the failure."""
    config = write_config(tmp_path, seeds=2)
    config.write_text(
        config.read_text().replace(
            'tables = ["accuracy"]',
            'tables = ["accuracy", "efficiency", "noise", "runtime", "parameters", "table3"]',
        )
        + "[planes]\nX = {normal = [1, 0, 0], offset = 100000.0}\nZ = {normal = [0, 0, 1], "
        "offset = 0.0}\n[sweep]\nnoise.encoder = [0.0, 1e-4]\n"
    )
    out = tmp_path / "out"
    assert run(config, "--out", out) == 0
    printed = capsys.readouterr().out
    for name in ("accuracy", "efficiency", "noise", "runtime", "parameters", "table3"):
        assert (out / "tables" / f"{name}.md").exists(), name
    assert (
        "no trial of the first seed has a simulated data set for lm"
        in (out / "tables" / "parameters.md").read_text()
    )
    assert "failed x8: setting failed: InputError: field 'planes': could only place 0 of 11" in (
        " ".join(printed.split())
    )
    assert all(len(line) <= 100 for line in printed.splitlines()), printed
