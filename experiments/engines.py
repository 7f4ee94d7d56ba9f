"""Where the tasks of ``planecal run`` run: here one by one, in a pool of local processes, or
on a ``dask.distributed`` cluster; and the checks of the ``--device`` option against them.

Trust: a cluster's results come back pickled, and unpickling runs code, so whoever controls the
scheduler or any worker of ``--scheduler ADDRESS`` can run code in this process (and the tasks
sent there may be read).  Connect only to a cluster you control; across a network you do not
trust, use a ``tls://`` address with ``--tls-ca-file``/``--tls-cert``/``--tls-key`` (Dask's
mutual TLS: both sides prove a certificate signed by your CA, traffic is encrypted).  Serial
runs and ``--jobs`` pools stay on this machine, and ``--scheduler local`` listens on loopback."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import logging
import multiprocessing
import os
import queue
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from planecal.experiments.schema import Config, supports_device
from planecal.experiments.trials import Task, run_task, task_parts
from planecal.models.errors import InputError
from planecal.models.numerics import (
    MMAP_THRESHOLD,
    TRIM_THRESHOLD,
    one_blas_thread_from_now,
    reuse_freed_memory,
)
from planecal.solvers.base import REGISTRY

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
DEVICE_PATTERN = re.compile(r"cpu|cuda(:\d+)?")
DASK_FIX = 'pip install -e ".[dask]"'
# Dask's nannies set glibc's malloc trim threshold in their workers to 64 KiB by default, which
# also turns off glibc's dynamic mmap threshold: every array over 128 KiB is then mapped and
# unmapped afresh, and the page faults slow every task down.  A LocalCluster lives for one run, so
# its workers get the thresholds this process sets (reuse_freed_memory), through the variables
# glibc reads at a process's start.
DASK_WORKER_MALLOC = {
    "distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": str(MMAP_THRESHOLD),
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": str(TRIM_THRESHOLD),
}
WORKER_WAIT_S = 60  # how long an existing cluster may take to show its first worker
QUEUE_POLL_S = 0.2  # how often the pool's queue of rows is left to look at finished tasks
PARENT_POLL_S = 1.0  # how often a pool worker checks that the run that started it is alive
PR_SET_PDEATHSIG = 1  # Linux's prctl option: the signal a process gets when its parent dies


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
def open_engine(scheduler: str | None, jobs: int | None, security=None) -> Iterator[Engine]:
    """Serial (jobs 1), a process pool (``--jobs N``), a LocalCluster (``--scheduler local``, N
    workers, default one per core) or the cluster of an existing scheduler (its own workers,
    reached with Dask's ``security``, see :func:`dask_security`)."""
    if scheduler is None:
        jobs = jobs or 1
        yield Engine(
            jobs,
            "this machine",
            _serial_results if jobs == 1 else (lambda tasks: _pool_results(tasks, jobs)),
            _here,
        )
        return
    distributed = import_distributed()
    if scheduler == "local":
        from dask import config as dask_config

        workers = jobs or os.cpu_count() or 1
        # every listener (scheduler, workers, nannies, their HTTP servers) on loopback, random ports
        loopback = {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
        with _sigint_handled_by(signal.SIG_IGN), dask_config.set(DASK_WORKER_MALLOC):
            # SIG_IGN by the cluster's processes: Ctrl-C stops this one only.  Their logs below
            # CRITICAL are not shown: a task's failure reaches this process through its future
            # (and its row), while a worker still busy when a Ctrl-C closes the scheduler logs an
            # ERROR traceback of its failed heartbeat (1 interrupted run in 12 on a loaded machine)
            cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                protocol="tcp",
                scheduler_kwargs=loopback,
                silence_logs=logging.CRITICAL,
            )
        with _quiet_on_interrupt(), cluster, distributed.Client(cluster) as client:
            yield Engine(
                workers,
                f"a LocalCluster at {cluster.scheduler_address}",
                lambda tasks: _dask_results(client, tasks),
                _here,
            )
        return
    try:
        client = distributed.Client(scheduler, security=security)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(
            f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}", field="scheduler"
        ) from None
    with _quiet_on_interrupt(), client:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise InputError(
                f"the Dask scheduler at {scheduler} has no workers after {WORKER_WAIT_S} s (start "
                f"some: dask-worker {scheduler})",
                field="scheduler",
            ) from None
        missing = workers_missing(client, run_task.__module__)
        if missing:
            raise InputError(
                f"{len(missing)} Dask worker(s) ({', '.join(missing[:3])}) cannot import planecal: "
                f"install it on every worker ({DASK_FIX})",
                field="scheduler",
            )
        yield Engine(
            sum(client.nthreads().values()),
            f"the Dask scheduler at {scheduler}",
            lambda tasks: _dask_results(client, tasks),
            lambda fn: list(client.run(fn).values()),
        )


def dask_security(scheduler: str | None, ca_file: str | None, cert: str | None, key: str | None):
    """Dask's TLS settings (``distributed.security.Security``, encryption required) for a
    ``tls://`` scheduler from the CA, certificate and key files (the key may be in the
    certificate's file), or None where none is given; checked against the address."""
    files = {"ca_file": ca_file, "cert": cert, "key": key}
    tls = scheduler is not None and scheduler.startswith("tls://")
    if not any(files.values()):
        if tls:
            raise InputError(
                "a tls:// scheduler needs `ca_file` and `cert` (and `key` unless the "
                "certificate's file holds it)",
                field="scheduler",
            )
        return None
    if not tls:
        raise InputError(
            f"`ca_file`, `cert` and `key` secure a tls:// scheduler address, not {scheduler!r}",
            field="scheduler",
        )
    for flag, path in files.items():
        if path is None and flag != "key":
            raise InputError("is needed with a tls:// scheduler", field=flag)
        if path is not None and not os.path.isfile(path):
            raise InputError("no such file", file=path, field=flag)
    from distributed.security import Security

    return Security(
        tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key, require_encryption=True
    )


def import_distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(
            f"a Dask scheduler needs dask.distributed, which is not installed ({DASK_FIX})",
            field="scheduler",
        ) from None
    return distributed


def workers_missing(client, module: str) -> list[str]:
    """The workers that cannot import ``module`` (a task
    of theirs would never deserialise: it hangs)."""
    found = client.run(importlib.util.find_spec, module, on_error="return")
    return sorted(w for w, spec in found.items() if spec is None or isinstance(spec, BaseException))


def _serial_results(tasks: Sequence[Task]) -> Iterator[list[dict]]:
    for task in tasks:
        yield from task_parts(task)


def _start_method(tasks: Sequence[Task]) -> str:
    """``fork`` on Linux where every trial runs on the CPU: a forked worker starts with planecal
    imported (a spawned one imports it and the back-ends, torch among them, first).  ``spawn``
    elsewhere: macOS's system libraries are not safe to use after a fork, and CUDA cannot be used
    in a process forked from one that has touched it."""
    on_cpu = all(trial.device in (None, "cpu") for task in tasks for trial in task)
    return "fork" if sys.platform.startswith("linux") and on_cpu else "spawn"


def _pool_results(tasks: Sequence[Task], jobs: int) -> Iterator[list[dict]]:
    """Each task in one of ``jobs`` worker processes (:func:`_start_method`), which take the next
    task from one shared queue as they finish theirs, so none idles while another has a task
    waiting.  A worker sends its rows back through a queue as they complete
    (:func:`.trials.task_parts`), so this process saves them before the task ends."""
    if len(tasks) <= 1:  # no parallelism to gain: spare the processes' start
        yield from _serial_results(tasks)
        return
    context = multiprocessing.get_context(_start_method(tasks))
    parts = context.Queue()
    complete = False
    with _single_threaded_children():
        pool = ProcessPoolExecutor(
            max_workers=min(jobs, len(tasks)),
            mp_context=context,
            initializer=_pool_worker,
            initargs=(parts, os.getpid()),
        )
        try:
            futures = {pool.submit(_stream_task, task) for task in tasks}
            sent = received = 0  # rows the finished tasks sent, rows taken off the queue
            while futures or received < sent:
                try:
                    part = parts.get(timeout=QUEUE_POLL_S)
                except queue.Empty:
                    finished = {f for f in futures if f.done()}
                    sent += sum(f.result() for f in finished)  # a worker's crash is raised here
                    futures.difference_update(finished)
                    continue
                received += len(part)
                yield part
            complete = True
        finally:
            if complete:
                pool.shutdown()
            else:
                _stop(pool)


def _stop(pool: ProcessPoolExecutor) -> None:
    """End a pool whose run stops early (Ctrl-C, an error, its rows no longer wanted): the queued
    tasks cancelled and the workers terminated, not waited for.  A running task would finish for
    nobody, and a worker whose rows fill the queue's pipe, read no more, never exits: waiting
    for it hung a Ctrl-C'd run of 400 seeds.  The executor offers no way to end a running task,
    hence its (long-stable) table of worker processes."""
    workers = list(pool._processes.values())
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        worker.terminate()
    for worker in workers:
        worker.join()


_parts_queue = None  # in a pool worker: where its rows go


def _pool_worker(parts, parent: int) -> None:
    """Set up a pool worker: its queue of rows, SIGINT ignored, BLAS on one thread (a forked
    worker has the run's BLAS, loaded before :func:`_single_threaded_children` set the thread
    variables), freed memory kept for reuse (a spawned worker starts with glibc's defaults), and a
    watch that ends it when the parent dies (a SIGKILLed run must not leave its workers computing
    for nobody)."""
    global _parts_queue
    _parts_queue = parts
    signal.signal(
        signal.SIGINT, signal.SIG_IGN
    )  # a Ctrl-C reaches the whole group: the run alone ends it
    one_blas_thread_from_now()
    reuse_freed_memory()
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """End this process when ``parent`` dies: on Linux at once, by the SIGKILL the kernel sends
    it then (prctl PR_SET_PDEATHSIG; the kernel watches the thread that started the process, and
    the run starts its pools from its main thread), elsewhere within PARENT_POLL_S."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    while os.getppid() == parent:  # also the parent that died before the prctl
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def _stream_task(task: Task) -> int:
    """Run ``task`` in a pool worker, putting its rows
    on the queue as they complete; their count."""
    count = 0
    for part in task_parts(task):
        _parts_queue.put(part)
        count += len(part)
    return count


def _dask_results(client, tasks: Sequence[Task]) -> Iterator[list[dict]]:
    futures = client.map(run_task, tasks, pure=False)
    try:
        for future in import_distributed().as_completed(futures):
            yield future.result()
    finally:
        client.cancel(futures)


@contextlib.contextmanager
def _sigint_handled_by(handler):
    """SIGINT handled by ``handler`` within (only the main thread can set it:
    elsewhere, as it was).  With ``signal.SIG_IGN``, child processes started
    within inherit it: a Ctrl-C, sent to the whole process group, then interrupts
    only this process, not every worker with a traceback of its own."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _quiet_on_interrupt():
    """A Ctrl-C within silences logging until the block has unwound: distributed logs tracebacks
    of the calls the KeyboardInterrupt cuts short, and the one line 'interrupted' is to be all."""

    def interrupt(signum, frame):
        logging.disable(logging.CRITICAL)
        raise KeyboardInterrupt

    with _sigint_handled_by(interrupt):
        try:
            yield
        finally:
            logging.disable(logging.NOTSET)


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
        raise InputError(f"`device` must be cpu, cuda or cuda:N, got {device!r}", field="device")
    if not any(supports_device(REGISTRY[s.backend]) for s in config.solvers):
        with_device = sorted(name for name, cls in REGISTRY.items() if supports_device(cls))
        raise InputError(
            f"`device` applies to {', '.join(with_device)}, and {config.path} runs none of them",
            field="device",
        )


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
        raise InputError(
            f"`device={device!r}`: {'; '.join(problems)} on {engine.where}; leave `device` out to "
            "run on the CPU",
            field="device",
        )
