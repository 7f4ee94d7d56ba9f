"""``planecal run CONFIG.toml|NAME [--out DIR] [--jobs N] [--scheduler ADDRESS|local]
[--device cuda]``: an experiment config run by :func:`planecal.run_experiment`
(:func:`planecal.experiments.runner.run_experiment`)."""

from __future__ import annotations

from planecal.experiments.engines import DASK_FIX, dask_security
from planecal.experiments.progress import PROGRESS_EVERY_S
from planecal.experiments.runner import SEEDS_PER_TASK, run_experiment


def add_arguments(parser) -> None:
    parser.add_argument(
        "config",
        help="experiment config: a TOML file (docs/configs.md) or the name of a "
        "shipped one (planecal configs lists them)",
    )
    parser.add_argument(
        "--out",
        help="output directory (default: runs/<config name>); re-running into "
        "it resumes, skipping the rows already in its runs.csv",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        help="tasks run in parallel processes (default 1); with "
        "--scheduler local, the LocalCluster's workers (default: one per core)",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the tasks on a dask.distributed cluster: its scheduler's address "
        "(tcp://host:8786, tls://host:8786), or 'local' for a LocalCluster on this machine, on "
        f"loopback only (needs {DASK_FIX}).  Results come back pickled: connect only to a cluster "
        "you control, over tls:// across an untrusted network",
    )
    for flag, what in (
        ("--tls-ca-file", "the CA that signed the cluster's certificates"),
        ("--tls-cert", "this client's certificate"),
        ("--tls-key", "its private key"),
    ):
        parser.add_argument(flag, metavar="FILE", help=f"for a tls:// --scheduler: {what} (PEM)")
    parser.add_argument(
        "--batch-size",
        type=int,
        metavar="N",
        help="at most N seeds of one setting per "
        "task: simulated together, and solved in one call by a back-end that batches "
        f"(hopfield, lstsq, osqp, huber) [{SEEDS_PER_TASK}, split so that every worker gets "
        "some]; 1 runs them one by one",
    )
    parser.add_argument(
        "--device",
        help="torch device of the back-ends that have one (hopfield): cpu, cuda "
        "or cuda:N [the config's option, else cpu]",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar or lines")
    parser.add_argument(
        "--progress-every",
        type=float,
        default=PROGRESS_EVERY_S,
        metavar="SECONDS",
        help="where stderr is not a terminal, a progress line at most this often "
        f"[{PROGRESS_EVERY_S:g}]",
    )


def main(args) -> int:
    security = dask_security(args.scheduler, args.tls_ca_file, args.tls_cert, args.tls_key)
    run_experiment(
        args.config,
        args.out,
        jobs=args.jobs,
        scheduler=args.scheduler,
        security=security,
        batch_size=args.batch_size,
        device=args.device,
        progress=not args.no_progress,
        progress_every=args.progress_every,
    )
    return 0
