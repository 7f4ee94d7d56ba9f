"""glibc's malloc keeps the memory numpy frees for the next pass (models/numerics.py)."""

import platform
import subprocess
import sys

import pytest

from planecal import cli
from planecal.experiments import engines

# Jacobian passes over 25 robots' configurations (one parameter column per robot, as the
# alignment of a task's rows runs them): by default glibc returns the freed temporaries to the
# system after each pass and faults them in again on the next (~1 300 faults a pass here).
FAULTS_PER_PASS = """
import resource
import numpy as np
from planecal.models.chain import Readings
from planecal.models.kinematics import tip_jacobian
from planecal.models.robots import load_robot

robot, rng = load_robot("puma560-paper"), np.random.default_rng(0)
readings = Readings.with_trig(rng.uniform(-2.0, 2.0, (4096, 6)))
params = robot.parameters[:, None] + 1e-4 * rng.standard_normal((robot.parameters.size, 25))
owner = np.repeat(np.arange(25), 200)[:4096]
for _ in range(3):
    tip_jacobian(robot, readings, params, owner)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    tip_jacobian(robot, readings, params, owner)
faults_per_pass = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20
"""
PASSES = f"""
import sys
from planecal.models.numerics import reuse_freed_memory

if not reuse_freed_memory():
    sys.exit(3)
{FAULTS_PER_PASS}
print(faults_per_pass)
"""
PAGES = 24 * 3 * 4096 * 8 // 4096  # the Jacobian each pass returns alone fills 576 pages


def test_a_pass_reuses_the_memory_the_last_one_freed():
    done = subprocess.run([sys.executable, "-c", PASSES], capture_output=True, text=True)
    if done.returncode == 3:
        pytest.skip("not glibc: malloc's thresholds cannot be set")
    assert done.returncode == 0, done.stderr
    assert float(done.stdout) < 0.02 * PAGES


def test_a_runs_local_cluster_workers_reuse_it_too():
    """Dask's nannies set glibc's trim threshold to 64 KiB in their workers, which also turns off
    its dynamic mmap threshold; a run's LocalCluster gives its workers the command's thresholds."""
    distributed = pytest.importorskip("distributed")
    if platform.libc_ver()[0] != "glibc":
        pytest.skip("not glibc: malloc's thresholds cannot be set")

    def faults_per_pass(code):
        scope = {}
        exec(code, scope)
        return scope["faults_per_pass"]

    with engines.open_engine("local", 1):
        found = distributed.get_client().run(faults_per_pass, FAULTS_PER_PASS)
    assert len(found) == 1 and all(faults < 0.02 * PAGES for faults in found.values()), found


def test_the_command_sets_it_before_running(monkeypatch):
    calls = []
    monkeypatch.setattr(cli, "reuse_freed_memory", lambda: calls.append("set"))
    monkeypatch.setattr(cli, "execute", lambda args: calls.append("run") or 0)
    monkeypatch.setattr(sys, "argv", ["planecal", "configs"])
    assert cli.entry() == 0
    assert calls == ["set", "run"]
