"""The ``planecal`` command line.  Each subcommand lives in its own module, imported only when
used, which exposes ``add_arguments(parser)`` and ``main(args) -> int``; ``planecal --help`` and
``--version`` import neither numpy nor the models."""

from __future__ import annotations

import argparse
import gc
import importlib
import io
import os
import re
import shlex
import sys
import warnings
from typing import TYPE_CHECKING

from planecal.threads import one_blas_thread_for_this_process, planecal_blas

if TYPE_CHECKING:
    from planecal.models.errors import PlanecalError

COMMANDS = {
    "run": ("planecal.cli.run", "run an experiment config and tabulate the back-ends"),
    "configs": ("planecal.cli.configs", "list the shipped experiment configs and their questions"),
    "calibrate": ("planecal.cli.calibrate", "calibrate a robot from its touches on planes"),
    "predict": ("planecal.cli.predict", "tip positions of a robot model for joint readings"),
    "plan": ("planecal.cli.plan", "plan where to touch: fewer touches for the same accuracy"),
    "identifiability": ("planecal.cli.identifiability", "what the touches can and cannot identify"),
    "import-urdf": (
        "planecal.cli.import_urdf",
        "the serial chain between two links of a URDF as a robot file",
    ),
    "export": (
        "planecal.cli.export",
        "a calibrated robot as a corrected URDF, UR calibration or JSON of corrections",
    ),
    "simulate": (
        "planecal.cli.simulate",
        "simulated touches by a robot with induced errors, to rehearse a calibration",
    ),
    "touches-from-bag": ("planecal.cli.touches_from_bag", "touches.csv from a ROS 1 or 2 bag"),
}


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors (an unknown option, a value of the wrong type, a missing
    argument) are one line on stderr, ``planecal CMD: error: MESSAGE``, and exit 2, as the
    commands' own errors are; the usage is shown by ``--help`` only.  Its subcommands' parsers
    are of this class too."""

    def error(self, message: str):
        from planecal.models.errors import one_line

        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, with the arguments of ``command`` only (every command's
    where None): the others are listed by name and help, so their modules (and what their help
    texts read) are not loaded for a command that does not use them."""
    parser = Parser(
        prog="planecal",
        description="Robot kinematic calibration from plane "
        "constraints (Zhong & Lewis, ICRA 1995).",
    )
    from planecal.calibration.provenance import planecal_version

    parser.add_argument("--version", action="version", version=f"planecal {planecal_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        cmd.set_defaults(module=module)
        if command in (None, name):
            importlib.import_module(module).add_arguments(cmd)
            cmd.set_defaults(flags=flags_of(cmd))
    return parser


# Library parameters that no command-line destination of the same name sets: each to the
# destinations of the flags that set it (several: any of them), used where the command has them all.
PARAMETER_FLAGS = {
    "noise_model": ("encoder_noise", "probe_step", "repeatability"),  # calibrate's NoiseModel
    "encoder": ("encoder_noise",),  # NoiseModel's (rad; the flag in the robot's angle unit)
    "retract_step": ("probe_step",),
    "prior_scales": ("prior_length", "prior_angle", "prior_tool"),  # calibrate's PriorScales
    "count": ("touches",),  # plan_touches's: plan --touches
    "base_link": ("base",),  # read_chain's: import-urdf --base, --tip
    "tip_link": ("tip",),
    "ca_file": ("tls_ca_file",),  # dask_security's: run --tls-ca-file, --tls-cert, --tls-key
    "cert": ("tls_cert",),
    "key": ("tls_key",),
}

# A parameter in a library message: its name in backticks, alone or with a value in Python's
# terms (`noise`, `solver='lm'`, `max_iterations=400`, `prior=True`).
PARAMETER = re.compile(r"`([A-Za-z_]\w*)(?:=([^`]*))?`")


def flags_of(parser: argparse.ArgumentParser) -> dict[str, str]:
    """The one table from the library's parameter names to this command's flags: each argument's
    destination (``noise``, ``max_iterations``) to its long option (``--noise``) or, for a
    positional argument, its name as the usage shows it; and each of :data:`PARAMETER_FLAGS`
    whose flags the command has to them (``noise_model``: the noise model's three flags)."""
    flags = {
        action.dest: (
            action.option_strings[-1] if action.option_strings else action.metavar or action.dest
        )
        for action in parser._actions
        if action.dest != "help"
    }
    for name, dests in PARAMETER_FLAGS.items():
        if name not in flags and all(dest in flags for dest in dests):
            flags[name] = " / ".join(flags[dest] for dest in dests)
    return flags


def in_flags(exc: PlanecalError, flags: dict[str, str]) -> str:
    """The error's one-line message in the command's terms: the field it names, where that is a
    parameter of the command, and every parameter its text names (:func:`flag_terms`), as the
    flag that sets it."""
    from planecal.models.errors import one_line

    message = one_line(exc)
    field = getattr(exc, "field", None)
    if field in flags:
        message = message.replace(f"field '{field}'", f"field '{flags[field]}'", 1)
    return flag_terms(message, flags)


def flag_terms(text: str, flags: dict[str, str]) -> str:
    """``text`` with each library parameter it names in backticks as the flag that sets it:
    `noise` as --noise, `solver='lm'` as --solver lm, `prior=True` as --prior; a parameter the
    command has no flag for stays as it is."""

    def flag(match: re.Match) -> str:
        name, value = match.groups()
        if name not in flags:
            return match.group(0)
        option = flags[name]
        if value is None or value == "True":
            return option
        return f"{option} {command_line_value(value)}"

    return PARAMETER.sub(flag, text)


def command_line_value(value: str) -> str:
    """A value as Python writes it (``'lm'``, ``['a1', 'd2']``, ``400``) as the command line takes
    it (``lm``, ``a1,d2``, ``400``)."""
    items = value[1:-1].split(",") if value[:1] == "[" and value[-1:] == "]" else [value]
    return ",".join(item.strip().strip("'\"") for item in items)


def command_named(argv: list[str]) -> str:
    """The command of ``argv``: its first word that is not an option (the top level's options
    take no value), or "" where there is none (``--help``, ``--version``)."""
    return next((word for word in argv if not word.startswith("-")), "")


def main(argv=None) -> int:
    """Run one command line (default the process's): :func:`execute` of :func:`parse`."""
    return execute(parse(argv))


def parse(argv=None) -> argparse.Namespace:
    """The arguments of one command line (default the process's), its command's module imported."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = build_parser(command_named(argv)).parse_args(argv)
    args.command_line = shlex.join(["planecal", *argv])  # for the provenance of what it writes
    return args


def execute(args: argparse.Namespace) -> int:
    """Run the command :func:`parse` read, with BLAS on one thread
    (:func:`~planecal.threads.planecal_blas`, as the library's functions run).  Bad input
    is one line on stderr (exit 2) with nothing before it: the warnings raised on the way (numpy's
    RuntimeWarnings of a doomed computation) are held back and shown only when the command
    succeeds.  Output cut short by its reader (``| head``) ends quietly."""
    from planecal.models.errors import PlanecalError

    with warnings.catch_warnings(record=True) as held:
        warnings.simplefilter("default")
        try:
            with planecal_blas():
                code = int(importlib.import_module(args.module).main(args) or 0)
        except PlanecalError as exc:
            print(
                f"planecal {args.command}: error: {in_flags(exc, getattr(args, 'flags', {}))}",
                file=sys.stderr,
            )
            return 2
        except KeyboardInterrupt:
            print(f"planecal {args.command}: interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:
            _silence_stdout()
            return 141  # as a shell reports a process ended by SIGPIPE
    for w in held:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    return code


def entry() -> int:
    """The ``planecal`` console script: :func:`main` on the process's arguments, with the objects
    of the modules the command imported frozen before it runs and all of them after it: they last
    as long as the process, and the garbage collections (and the interpreter's shutdown) would
    walk every one of them to find nothing to free.  The exit still runs the atexit handlers and
    flushes the streams.
    glibc's malloc keeps freed memory for reuse
    (:func:`~planecal.models.numerics.reuse_freed_memory`), and BLAS is loaded on one thread
    (:func:`~planecal.threads.one_blas_thread_for_this_process`)."""
    one_blas_thread_for_this_process()
    args = parse()
    reuse_freed_memory()
    gc.freeze()
    code = execute(args)
    gc.freeze()
    return code


def reuse_freed_memory() -> bool:
    """:func:`planecal.models.numerics.reuse_freed_memory`, imported on the call: the models load
    numpy, which ``--help`` does without."""
    from planecal.models.numerics import reuse_freed_memory as reuse

    return reuse()


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that flushing it at exit raises no second BrokenPipeError."""
    try:
        fd = sys.stdout.fileno()
    except (
        AttributeError,
        ValueError,
        io.UnsupportedOperation,
    ):  # not a real file (captured): nothing to flush
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)
