"""Large touch sets: the whole ``planecal calibrate`` process, its time and peak memory.

    python benchmarks/bench_large.py [--per-plane 12000 100000] [--repeats 7 3] [--data DIR]
                                     [--false-triggers RATE] [--encoder-noise SIGMA]

Ten planes (the paper's three base-aligned planes and a gauge plane, with six more parallel to
them; encoder noise 1e-5 rad; ``--false-triggers``, default 1e-4, the fraction of touches that
are false triggers, which the gate sets apart and refits without), written as the files a user
brings: ``--per-plane`` touches each,
so the defaults are 120 000 and 1 000 000 touches (a plane's simulation takes at most 100 000).
Then, per size, ``--repeats`` interleaved runs of three fresh processes: ``planecal calibrate``
(lm, point-to-plane, the default free set, summary printed), and two references on the same
files: the floor (the interpreter importing the calibrate command and reading the touches with
planecal's own reader, :func:`planecal.models.fastcsv.read_clean`, nothing checked or solved)
and a plain CSV reading (``csv.reader`` and a Python float per cell), all with their bytecode
cached as an installed package has it (an untimed first run writes it).  Printed: medians of wall
time and peak resident memory (``wait4``, per process), the ratio of calibrate to each reference
measured in the same run (CPU time, which other work on the machine inflates less than wall
time, too), and the targets (120 000 touches: 1 s and 0.5 GiB; 1 000 000: 3.5 s and 1 GiB).  On
a machine shared with other work read the ratios.  ``--encoder-noise SIGMA`` (the robot file's
angle unit, degrees) also times the weighted calibration declaring only that encoder noise: the
simulated probe quantisation is left undeclared, so the gate refuses the fit and the diagnosis's
leave-one-out refits run (a refusal should take well under a minute).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {120_000: (1.0, 0.5), 1_000_000: (3.5, 1.0)}  # touches: (seconds, GiB)
REFUSED = "refused weighted calibrate"  # exits 2, the refusal with its cause

FLOOR = """
import sys
import planecal.cli.calibrate
from planecal.models.checks import MAX_MAGNITUDE
from planecal.models.fastcsv import read_clean
names = ["plane"] + [f"q{j + 1}" for j in range(6)]
assert read_clean(sys.argv[1], names, "plane", MAX_MAGNITUDE) is not None
"""

PYTHON_CSV = """
import csv, sys
import planecal.cli.calibrate
with open(sys.argv[1], newline="") as handle:
    rows = list(csv.reader(handle))
values = [[float(cell) for cell in row[1:]] for row in rows[1:]]
"""


SIMULATE = """
import sys
from planecal.models.simulate import SimulatedPlane, SimulationSpec, paper_spec, simulate
base = paper_spec(gauge=True)
more = [("X2", 0, 450.0), ("X3", 0, 550.0), ("Y2", 1, 450.0), ("Y3", 1, 550.0), ("Z3", 2, 100.0),
        ("Z4", 2, 300.0)]
planes = base.planes + tuple(
    SimulatedPlane(label, tuple(float(i == axis) for i in range(3)), offset)
    for label, axis, offset in more
)
simulate(SimulationSpec(**{**base.__dict__, "planes": planes,
                           "touches_per_plane": int(sys.argv[1]), "encoder_noise": 1e-5,
                           "false_trigger_rate": float(sys.argv[3]), "seed": 0,
                           "test_configurations": 1})).write(sys.argv[2])
"""


def write_data(per_plane: int, directory: Path, false_triggers: float) -> dict[str, Path]:
    """The user's files for ``per_plane`` touches per plane, ``false_triggers`` the fraction of
    them a false trigger (1 to 5 mm short), simulated in a child process: this
    one stays small, so the processes it starts inherit no large resident image."""
    target = directory / f"ten-planes-{per_plane}-{false_triggers:g}"
    if not (target / "touches.csv").exists():
        subprocess.run(
            [sys.executable, "-c", SIMULATE, str(per_plane), str(target), str(false_triggers)],
            check=True,
        )
    return {name: target / name for name in ("robot.yaml", "touches.csv", "planes.yaml")}


def interpreter(data: Path) -> list[str]:
    """The timed processes' interpreter, its bytecode cached under ``data``: an installed package's
    modules are compiled at installation, but where PYTHONDONTWRITEBYTECODE is set (as in the
    development sessions) an editable install compiles planecal's modules at every start, inside
    calibrate's time and the floor's.  :func:`run` with ``cache=True`` fills it."""
    return [sys.executable, "-X", f"pycache_prefix={data / 'pycache'}"]


def run(argv: list[str], refused: bool = False, cache: bool = False) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak resident GiB of one fresh process, which
    must succeed (``refused``: must exit 2, a calibration refused with its cause); ``cache``: one
    that writes the bytecode of what it imports (an untimed first run)."""
    env = {k: v for k, v in os.environ.items() if not (cache and k == "PYTHONDONTWRITEBYTECODE")}
    start = time.perf_counter()
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != (2 if refused else 0):
        raise SystemExit(f"{' '.join(argv)} failed: {process.stderr.read().decode()}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 2**20


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-plane", type=int, nargs="+", default=[12000, 100000])
    parser.add_argument(
        "--repeats", type=int, nargs="+", default=[7, 3], help="per size (the last repeats)"
    )
    parser.add_argument(
        "--data", type=Path, default=Path(tempfile.gettempdir()) / "planecal-bench-large"
    )
    parser.add_argument(
        "--false-triggers",
        type=float,
        default=1e-4,
        help="fraction of touches that are false triggers (the gate sets them apart and refits)",
    )
    parser.add_argument(
        "--encoder-noise", type=float, help="also time the refused weighted calibration"
    )
    args = parser.parse_args(argv)
    args.data.mkdir(parents=True, exist_ok=True)
    for k, per_plane in enumerate(args.per_plane):
        files = write_data(per_plane, args.data, args.false_triggers)
        touches = 10 * per_plane
        python = interpreter(args.data)
        commands = {
            "calibrate": [
                *python,
                "-m",
                "planecal.cli",
                "calibrate",
                str(files["robot.yaml"]),
                str(files["touches.csv"]),
                "--planes",
                str(files["planes.yaml"]),
                "--solver",
                "lm",
            ],
            "floor (imports + read_clean)": [*python, "-c", FLOOR, str(files["touches.csv"])],
            "csv.reader + float per cell": [*python, "-c", PYTHON_CSV, str(files["touches.csv"])],
        }
        if args.encoder_noise is not None:
            commands[REFUSED] = [*commands["calibrate"], "--encoder-noise", str(args.encoder_noise)]
        if k == 0:
            for name, command in commands.items():
                run(command, refused=name == REFUSED, cache=True)
        samples = {name: [] for name in commands}
        for _ in range(args.repeats[min(k, len(args.repeats) - 1)]):
            for (
                name,
                command,
            ) in commands.items():  # interleaved: load from other work hits all alike
                samples[name].append(run(command, refused=name == REFUSED))
        wall, cpu, memory = (
            {name: statistics.median(s[k] for s in runs) for name, runs in samples.items()}
            for k in range(3)
        )
        print(f"{touches} touches, median of {len(samples['calibrate'])} interleaved runs:")
        for name in commands:
            ratio = (
                ""
                if name in ("calibrate", REFUSED)
                else f"  calibrate / this: wall "
                f"{wall['calibrate'] / wall[name]:.2f}, CPU {cpu['calibrate'] / cpu[name]:.2f}"
            )
            print(
                f"  {name:36s} wall {wall[name]:6.2f} s  CPU {cpu[name]:6.2f} s  "
                f"{memory[name]:5.2f} GiB{ratio}"
            )
        if touches in TARGETS:
            seconds, gib = TARGETS[touches]
            ok = wall["calibrate"] <= seconds and memory["calibrate"] <= gib
            print(
                f"  target {seconds:g} s and {gib:g} GiB: {'met' if ok else 'MISSED'} on this "
                "machine now"
            )


if __name__ == "__main__":
    main()
