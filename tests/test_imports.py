"""The command line loads only what a command needs: ``--help`` and a calibration with lm (or huber,
on an unbounded fit) import neither torch nor cvxpy (nor casadi, nor matplotlib without --report,
nor pandas: the touches are read with numpy, nor scipy's packages, scipy itself included:
LAPACK comes from its compiled module alone, nor numpy.ma, which a plain
``np.unique`` loads, nor importlib.metadata: the version is ``planecal._version``'s), and
``--help`` not even numpy; checked in a fresh interpreter so no other test's imports count."""

import json
import subprocess
import sys

import pytest

HEAVY = (
    "torch",
    "cvxpy",
    "casadi",
    "matplotlib",
    "scipy",
    "scipy.optimize",
    "scipy.special",
    "scipy.linalg",
    "pandas",
    "numpy.ma",
    "importlib.metadata",
)
HELP_ONLY = ("numpy", "planecal.models")  # what --help needs none of

PROBE = f"""
import json, sys
from planecal import cli
try:
    code = cli.main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
loaded = [m for m in {HEAVY + HELP_ONLY!r} if m in sys.modules]
print(json.dumps({{"code": code, "loaded": loaded}}))
"""


def loaded_by(*argv) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def paper_files(tmp_path_factory):
    from planecal.models.simulate import paper_spec, simulate

    return simulate(paper_spec(gauge=True, touches_per_plane=12, seed=3)).write(
        tmp_path_factory.mktemp("paper")
    )


def test_help_imports_no_heavy_back_end_nor_numpy():
    assert loaded_by("--help") == {"code": 0, "loaded": []}
    assert loaded_by("--version") == {"code": 0, "loaded": []}


@pytest.mark.parametrize("solver", ["lm", "huber"])  # huber needs cvxpy only for a bounded fit
def test_calibrate_imports_no_heavy_back_end(paper_files, solver):
    p = paper_files
    probe = loaded_by(
        "calibrate",
        str(p["robot.yaml"]),
        str(p["touches.csv"]),
        "--planes",
        str(p["planes.yaml"]),
        "--solver",
        solver,
    )
    assert probe["code"] == 0 and not set(probe["loaded"]) & set(HEAVY)
    assert {"numpy", "planecal.models"} <= set(probe["loaded"])  # the probe sees what is loaded


LAPACK_PROBE = """
import sys
from planecal.models import numerics
alone = "scipy" not in sys.modules and "scipy.linalg._flapack" in sys.modules
import scipy.linalg, scipy.linalg.lapack
import numpy as np
a = np.array([[4.0, 1.0], [1.0, 3.0]])
same = scipy.linalg.lapack.dpotrf is numerics.lapack.dpotrf
print(alone, same, np.allclose(scipy.linalg.cholesky(a), np.triu(numerics.cholesky(a))))
"""


def test_lapack_loads_alone_and_scipy_linalg_takes_it_later():
    """numerics loads scipy's compiled LAPACK module without the scipy.linalg package; importing
    scipy.linalg afterwards (a user's code, another back-end) works and shares it."""
    out = subprocess.run(
        [sys.executable, "-c", LAPACK_PROBE], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["True", "True", "True"]


FALLBACK_PROBE = """
import importlib.machinery, sys
importlib.machinery.EXTENSION_SUFFIXES[:] = [".no-such-suffix"]  # the module is not found
from planecal.models import numerics
import scipy.linalg.lapack
print("scipy.linalg" in sys.modules, numerics.lapack is scipy.linalg.lapack)
"""


def test_lapack_falls_back_to_scipy_linalg_where_its_module_is_not_found():
    out = subprocess.run(
        [sys.executable, "-c", FALLBACK_PROBE], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["True", "True"]
