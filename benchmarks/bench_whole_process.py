"""The whole ``planecal`` process as a user runs it: wall and CPU time, default environment and
one BLAS thread side by side (not a test).

    python benchmarks/bench_whole_process.py [--repeats 5] [--busy] [--cases small large help]
                                             [--tree LABEL=DIR ...] [--skip-installed]
                                             [--data DIR]

Three cases, each a fresh process of the ``planecal`` console script:

- ``small``: ``planecal calibrate`` with its defaults on a 15-joint chain touching one table of
  unknown pose 21 times (63 parameters; the leave-one-out model choice runs), the data set
  ``tests/test_small_data.py`` builds (``table_case(21, 0)``);
- ``large``: ``planecal calibrate`` with its defaults on 120 000 touches (the paper's PUMA 560,
  three base-aligned planes and a gauge plane, 30 000 touches each, encoder noise 1e-5 rad);
- ``help``: ``planecal --help``.

Each runs in the default environment (no BLAS or OpenMP thread variable set; the variables of
this process's environment that set them are removed) and with ``OPENBLAS_NUM_THREADS=1``,
interleaved, ``--repeats`` times; CPU time is user + system of the process and its children
(``wait4``).  Printed: medians and ranges, and the default environment's median over the one
thread's.  ``--busy`` runs every case a second time beside two busy processes (a pure-Python
loop each, started here and ended after the last run).  ``--tree LABEL=DIR`` runs every case
once per tree as well, in the same interleaving: DIR holds a ``planecal`` package laid out as
installed (``planecal/models``, ``planecal/solvers``, ``planecal/experiments`` inside it), put
first on the path; the installed one is ``installed`` (``--skip-installed``: the trees only).
Bytecode is cached under the data directory (an untimed first run writes it), as an installed
package has it.  ``--instructions``: each case once per tree under valgrind's cachegrind
(``--cache-sim=no``), its instruction count printed instead of times: on a machine whose speed
drifts, a deterministic measure of the work the process does (not of its time: a cache miss or a
page fault counts nothing), in the default environment only.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

THREAD_VARIABLES = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)
TESTS = Path(__file__).resolve().parent.parent / "tests"

SMALL = """
import importlib.util, sys
spec = importlib.util.spec_from_file_location("small_data", sys.argv[1])
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
module.table_case(21, 0).write(sys.argv[2])
"""

LARGE = """
import sys
from planecal.models.simulate import paper_spec, simulate
simulate(paper_spec(gauge=True, touches_per_plane=30000, encoder_noise=1e-5, seed=0,
                    test_configurations=1)).write(sys.argv[1])
"""


def write_data(directory: Path) -> dict[str, Path]:
    """The user's files of the small and the large case (written once, in child processes)."""
    small, large = directory / "chain15-21", directory / "paper-30000"
    if not (small / "touches.csv").exists():
        script = [SMALL, str(TESTS / "test_small_data.py"), str(small)]
        subprocess.run([sys.executable, "-c", *script], check=True)
    if not (large / "touches.csv").exists():
        subprocess.run([sys.executable, "-c", LARGE, str(large)], check=True)
    return {"small": small, "large": large}


def commands(data: dict[str, Path]) -> dict[str, list[str]]:
    """Each case's argv: the console script next to this interpreter (``python -m planecal.cli``
    where there is none)."""
    script = Path(sys.executable).with_name("planecal")
    planecal = [str(script)] if script.exists() else [sys.executable, "-m", "planecal.cli"]

    def calibrate(d: Path) -> list[str]:
        return [*planecal, "calibrate", str(d / "robot.yaml"), str(d / "touches.csv")] + [
            "--planes",
            str(d / "planes.yaml"),
        ]

    return {
        "small": calibrate(data["small"]),
        "large": calibrate(data["large"]),
        "help": [*planecal, "--help"],
    }


def environment(one_thread: bool, cache: Path, tree: str | None, write: bool = False) -> dict:
    """This process's environment without the thread variables (OPENBLAS_NUM_THREADS=1 with
    ``one_thread``), bytecode cached under ``cache`` (written only where ``write``), ``tree``
    first on the path."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    if write:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    if one_thread:
        env["OPENBLAS_NUM_THREADS"] = "1"
    if tree is not None:
        env["PYTHONPATH"] = tree
    return env


def run(argv: list[str], env: dict) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, with its children) of one process, which must
    succeed."""
    start = time.perf_counter()
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {process.stderr.read().decode()}")
    process.stderr.close()
    return wall, usage.ru_utime + usage.ru_stime


def instructions(argv: list[str], env: dict) -> int:
    """The instructions one process (which must succeed) executes, counted by cachegrind."""
    valgrind = ["valgrind", "--tool=cachegrind", "--cache-sim=no"]
    valgrind.append("--cachegrind-out-file=/dev/null")
    out = subprocess.run([*valgrind, *argv], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed under valgrind: {out.stderr[-2000:]}")
    counted = re.search(r"I\s+refs:\s+([\d,]+)", out.stderr)
    return int(counted.group(1).replace(",", ""))


def busy_processes(count: int) -> list[subprocess.Popen]:
    """``count`` processes that each keep one core busy until ended."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def summary(samples: list[tuple[float, float]]) -> tuple[float, float, str]:
    wall, cpu = [s[0] for s in samples], [s[1] for s in samples]
    spread = f"{min(wall):.2f}-{max(wall):.2f}"
    return statistics.median(wall), statistics.median(cpu), spread


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cases", nargs="+", default=["small", "large", "help"])
    parser.add_argument("--busy", action="store_true", help="also beside two busy processes")
    parser.add_argument("--tree", action="append", default=[], metavar="LABEL=DIR")
    parser.add_argument("--skip-installed", action="store_true")
    parser.add_argument("--instructions", action="store_true", help="count, under valgrind")
    parser.add_argument(
        "--data", type=Path, default=Path(tempfile.gettempdir()) / "planecal-bench-whole"
    )
    args = parser.parse_args(argv)
    args.data.mkdir(parents=True, exist_ok=True)
    argvs = commands(write_data(args.data))
    trees = ({} if args.skip_installed and args.tree else {"installed": None}) | {
        label: str(Path(d).resolve()) for label, d in (t.split("=", 1) for t in args.tree)
    }
    caches = {label: args.data / f"pycache-{k}" for k, label in enumerate(trees)}
    for label, tree in trees.items():  # untimed: writes the bytecode
        for case in args.cases:
            run(argvs[case], environment(False, caches[label], tree, write=True))
    if args.instructions:
        if not shutil.which("valgrind"):
            raise SystemExit("--instructions needs valgrind on the PATH")
        print("instructions executed (cachegrind), default environment")
        for case in args.cases:
            counts = {
                label: instructions(argvs[case], environment(False, caches[label], tree))
                for label, tree in trees.items()
            }
            first = next(iter(counts.values()))
            for label, count in counts.items():
                name = case + (f" [{label}]" if len(trees) > 1 else "")
                print(f"  {name:30s} {count / 1e9:7.3f} G  x{count / first:.3f}")
        return
    loads = [False, True] if args.busy else [False]
    keys = [
        (load, case, label, one)
        for load in loads
        for case in args.cases
        for label in trees
        for one in (False, True)
    ]
    samples = {key: [] for key in keys}
    uptime = [os.getloadavg()[0]]
    for load in loads:
        busy = busy_processes(2) if load else []
        try:
            for _ in range(args.repeats):  # interleaved: other work on the machine hits all alike
                for key in keys:
                    if key[0] == load:
                        _, case, label, one = key
                        env = environment(one, caches[label], trees[label])
                        samples[key].append(run(argvs[case], env))
        finally:
            for process in busy:
                process.kill()
                process.wait()
        uptime.append(os.getloadavg()[0])
    print(
        f"medians of {args.repeats} interleaved runs (load average {uptime[0]:.2f} before, "
        + ", ".join(f"{u:.2f}" for u in uptime[1:])
        + " after each pass); default environment | OPENBLAS_NUM_THREADS=1 | default / one"
    )
    for load in loads:
        for case in args.cases:
            for label in trees:
                rows = [summary(samples[(load, case, label, one)]) for one in (False, True)]
                (w0, c0, s0), (w1, c1, s1) = rows
                name = f"{case}{' beside 2 busy' if load else ''}" + (
                    f" [{label}]" if len(trees) > 1 else ""
                )
                print(
                    f"  {name:30s} wall {w0:5.2f} s ({s0}) CPU {c0:5.2f} s | wall {w1:5.2f} s "
                    f"({s1}) CPU {c1:5.2f} s | wall x{w0 / w1:.2f} CPU x{c0 / c1:.2f}"
                )
    if shutil.which("uptime"):
        subprocess.run(["uptime"], check=False)


if __name__ == "__main__":
    main()
