"""BLAS runs on one thread inside planecal's public functions and commands, and the caller's own
setting is back after each call, raised or returned; importing planecal changes nothing, and the
``planecal`` command's own process loads BLAS on one thread from the start."""

from __future__ import annotations

import inspect
import json
import os
import pickle
import subprocess
import sys

import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import planecal
from planecal import cli, threads
from planecal.calibration import flow
from planecal.models.errors import InputError
from planecal.models.simulate import paper_spec, simulate


def blas_threads() -> list[int]:
    """Each loaded BLAS library's threads, as threadpoolctl finds them afresh."""
    return [info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas"]


@pytest.fixture
def callers_limit():
    """A BLAS limit of the caller's own, 2 threads (skipped where BLAS will not take it)."""
    with threadpool_limits(limits=2, user_api="blas"):
        if set(blas_threads()) != {2}:
            pytest.skip("BLAS here does not run on 2 threads")
        yield


@pytest.fixture(scope="module")
def paper():
    return simulate(paper_spec(gauge=True, touches_per_plane=12, seed=3))


@pytest.fixture
def observed(monkeypatch):
    """The BLAS threads seen inside the calibration flow, at each fit it attempts."""
    seen = []
    attempt = flow.attempt

    def observing(*args, **kwargs):
        seen.append(blas_threads())
        return attempt(*args, **kwargs)

    monkeypatch.setattr(flow, "attempt", observing)
    return seen


def test_calibrate_runs_blas_on_one_thread_and_restores_the_callers_limit(
    paper, observed, callers_limit
):
    calibration = planecal.calibrate(paper.nominal, paper.planes, paper.touches)
    assert set(blas_threads()) == {2}
    assert calibration.result.ok
    assert observed and all(seen and set(seen) == {1} for seen in observed)


def test_the_callers_limit_is_restored_when_the_call_raises(callers_limit):
    with pytest.raises(InputError):
        planecal.load_robot("no-such-robot")
    assert set(blas_threads()) == {2}


def test_a_command_runs_blas_on_one_thread_and_restores_the_callers_limit(
    paper, observed, callers_limit, tmp_path, capsys
):
    p = paper.write(tmp_path / "paper")
    argv = ["calibrate", str(p["robot.yaml"]), str(p["touches.csv"]), "--planes"]
    assert cli.main([*argv, str(p["planes.yaml"])]) == 0
    assert set(blas_threads()) == {2}
    assert "calibrated" in capsys.readouterr().out
    assert observed and all(set(seen) == {1} for seen in observed)


def test_public_functions_keep_their_signature_and_docs_and_pickle_as_planecals():
    assert inspect.signature(planecal.calibrate) == inspect.signature(flow.calibrate)
    assert planecal.calibrate.__doc__ == flow.calibrate.__doc__
    assert planecal.calibrate.__wrapped__ is flow.calibrate
    assert pickle.loads(pickle.dumps(planecal.predict)) is planecal.predict
    assert not hasattr(planecal.Robot, "__wrapped__")  # classes are exported as they are


def test_a_nested_call_changes_nothing(callers_limit):
    with threads.planecal_blas():
        robot = planecal.load_robot("planar3")
        tips = planecal.predict(robot, [0.0, 0.0, 0.0])
        assert set(blas_threads()) == {1}
    assert set(blas_threads()) == {2}
    assert tips.shape == (1, 3)


def test_the_libraries_are_searched_again_only_after_an_import(monkeypatch):
    searches = []

    class Controller:
        def __init__(self):
            searches.append(1)

        def select(self, user_api):
            assert user_api == "blas"
            return type("Selection", (), {"lib_controllers": []})()

    monkeypatch.setattr("threadpoolctl.ThreadpoolController", Controller)
    monkeypatch.setattr(threads, "_pools", None)
    assert threads.blas_pools() == [] and threads.blas_pools() == []
    assert len(searches) == 1
    monkeypatch.setitem(sys.modules, "planecal_test_new_module", object())
    threads.blas_pools()
    assert len(searches) == 2


IMPORT_ALONE = """
import json, sys
import numpy, scipy.linalg
from threadpoolctl import threadpool_info, threadpool_limits

def threads():
    return sorted(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

limit = int(sys.argv[1]) if len(sys.argv) > 1 else None
seen = {}
with threadpool_limits(limits=limit, user_api="blas"):
    seen["before"] = threads()
    import planecal
    seen["imported"] = threads()
    planecal.calibrate, planecal.predict  # loaded and wrapped, not called
    seen["loaded"] = threads()
print(json.dumps(seen))
"""


def child_environment(**variables) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in threads.BLAS_VARIABLES}
    env.pop("OMP_NUM_THREADS", None)
    return env | variables


@pytest.mark.parametrize("limit", [[], ["2"]])  # BLAS's own default, and a limit of the caller's
def test_importing_planecal_changes_no_limit(limit):
    out = subprocess.run(
        [sys.executable, "-c", IMPORT_ALONE, *limit],
        capture_output=True,
        text=True,
        check=True,
        env=child_environment(),
    )
    seen = json.loads(out.stdout)
    assert seen["before"] and seen["imported"] == seen["before"] == seen["loaded"]
    if limit and set(seen["before"]) != {2}:
        pytest.skip("BLAS here does not run on 2 threads")


COMMAND_PROCESS = """
import json, os, sys
from planecal.threads import BLAS_VARIABLES, one_blas_thread_for_this_process
if sys.argv[1] == "numpy first":
    import numpy
done = one_blas_thread_for_this_process()
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
print(json.dumps({
    "set": done,
    "variables": {name: os.environ.get(name) for name in BLAS_VARIABLES},
    "threads": sorted(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"),
}))
"""


def command_process(order: str, **variables) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", COMMAND_PROCESS, order],
        capture_output=True,
        text=True,
        check=True,
        env=child_environment(**variables),
    )
    return json.loads(out.stdout)


def test_the_command_loads_blas_on_one_thread_from_the_start():
    seen = command_process("planecal first")
    assert seen["set"] and set(seen["variables"].values()) == {"1"}
    assert seen["threads"] and set(seen["threads"]) == {1}


def test_the_command_keeps_a_thread_variable_the_user_set():
    seen = command_process("planecal first", OPENBLAS_NUM_THREADS="2")
    assert seen["set"] and seen["variables"].pop("OPENBLAS_NUM_THREADS") == "2"
    assert set(seen["variables"].values()) == {"1"}


def test_a_process_whose_blas_is_loaded_keeps_its_environment():
    seen = command_process("numpy first")
    assert not seen["set"] and set(seen["variables"].values()) == {None}
