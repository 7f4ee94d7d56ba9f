"""Where the tasks of ``planecal run`` run: here one by one, in a pool of local processes, or
on a ``dask.distributed`` cluster; and the checks of the ``--device`` option against them."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import multiprocessing
import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from planecal.models.errors import InputError
from planecal.solvers.base import REGISTRY

from .schema import Config, supports_device
from .trials import Task, run_task

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
DEVICE_PATTERN = re.compile(r"cpu|cuda(:\d+)?")
DASK_FIX = 'pip install -e ".[dask]"'
WORKER_WAIT_S = 60  # how long an existing cluster may take to show its first worker


@dataclass
class Engine:
    """``results(tasks)`` yields each task's rows as it completes, on ``workers`` in parallel;
    ``probe(fn)`` runs ``fn()`` where the tasks run (once per worker on a remote cluster)."""

    workers: int
    where: str
    results: Callable[[Sequence[Task]], Iterator[list[dict]]]
    probe: Callable[[Callable], list]


def _here(fn: Callable) -> list:
    return [fn()]


@contextlib.contextmanager
def open_engine(scheduler: str | None, jobs: int | None) -> Iterator[Engine]:
    """Serial (jobs 1), a process pool (``--jobs N``), a LocalCluster (``--scheduler local``, N
    workers, default one per core) or the cluster of an existing scheduler (its own workers)."""
    if scheduler is None:
        jobs = jobs or 1
        yield Engine(jobs, "this machine", _serial_results if jobs == 1 else
                     (lambda tasks: _pool_results(tasks, jobs)), _here)
        return
    distributed = import_distributed()
    if scheduler == "local":
        workers = jobs or os.cpu_count() or 1
        # every listener (scheduler, workers, nannies, their HTTP servers) on loopback, random ports
        loopback = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                      protocol="tcp", scheduler_kwargs=loopback) as cluster, \
                distributed.Client(cluster) as client:
            yield Engine(workers, f"a LocalCluster at {cluster.scheduler_address}",
                         lambda tasks: _dask_results(client, tasks), _here)
        return
    try:
        client = distributed.Client(scheduler)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}",
                         field="--scheduler") from None
    with client:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise InputError(f"the Dask scheduler at {scheduler} has no workers after {WORKER_WAIT_S} s (start "
                             f"some: dask-worker {scheduler})", field="--scheduler") from None
        missing = workers_missing(client, run_task.__module__)
        if missing:
            raise InputError(f"{len(missing)} Dask worker(s) ({', '.join(missing[:3])}) cannot import planecal: "
                             f"install it on every worker ({DASK_FIX})", field="--scheduler")
        yield Engine(sum(client.nthreads().values()), f"the Dask scheduler at {scheduler}",
                     lambda tasks: _dask_results(client, tasks), lambda fn: list(client.run(fn).values()))


def import_distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(f"--scheduler needs dask.distributed, which is not installed ({DASK_FIX})",
                         field="--scheduler") from None
    return distributed


def workers_missing(client, module: str) -> list[str]:
    """The workers that cannot import ``module`` (a task of theirs would never deserialise: it hangs)."""
    found = client.run(importlib.util.find_spec, module, on_error="return")
    return sorted(w for w, spec in found.items() if spec is None or isinstance(spec, BaseException))


def _serial_results(tasks: Sequence[Task]) -> Iterator[list[dict]]:
    for task in tasks:
        yield run_task(task)


def _pool_results(tasks: Sequence[Task], jobs: int) -> Iterator[list[dict]]:
    if len(tasks) <= 1:  # no parallelism to gain: spare the processes' start
        yield from _serial_results(tasks)
        return
    with _single_threaded_children(), ProcessPoolExecutor(
            max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_task, task) for task in tasks]
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()


def _dask_results(client, tasks: Sequence[Task]) -> Iterator[list[dict]]:
    futures = client.map(run_task, tasks, pure=False)
    try:
        for future in import_distributed().as_completed(futures):
            yield future.result()
    finally:
        client.cancel(futures)


@contextlib.contextmanager
def _single_threaded_children():
    """Worker processes use one BLAS/OpenMP thread each (they share the cores between them)."""
    saved = {v: os.environ.get(v) for v in THREAD_VARIABLES}
    for v in THREAD_VARIABLES:
        os.environ.setdefault(v, "1")
    try:
        yield
    finally:
        for v, value in saved.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


# -- devices ------------------------------------------------------------------------------------

def check_device_option(config: Config, device: str) -> None:
    """``--device`` must name a torch device and apply to a back-end of the config."""
    if not DEVICE_PATTERN.fullmatch(device):
        raise InputError(f"--device must be cpu, cuda or cuda:N, got {device!r}", field="--device")
    if not any(supports_device(REGISTRY[s.backend]) for s in config.solvers):
        with_device = sorted(name for name, cls in REGISTRY.items() if supports_device(cls))
        raise InputError(f"--device applies to {', '.join(with_device)}, and {config.path} runs none of them",
                         field="--device")


def cuda_problem(device: str) -> str | None:
    """Why torch cannot run on the CUDA ``device`` in this process, or None where it can."""
    try:
        import torch
    except ImportError:
        return "torch is not installed"
    if not torch.cuda.is_available():
        return f"torch {torch.__version__} sees no CUDA device"
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        return f"torch sees {torch.cuda.device_count()} CUDA device(s), no {device}"
    return None


def check_device_available(engine: Engine, device: str) -> None:
    problems = sorted({p for p in engine.probe(functools.partial(cuda_problem, device)) if p})
    if problems:
        raise InputError(f"--device {device}: {'; '.join(problems)} on {engine.where}; leave --device out to "
                         "run on the CPU", field="--device")
