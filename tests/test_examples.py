"""The worked example of docs/real-robot.md runs end to end: URDF in, ROS recording -> touches,
identifiability, calibration with a report, predict, URDF and JSON out."""

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "real-cell"


def test_real_cell_example_runs_end_to_end(tmp_path):
    env = os.environ | {
        "PLANECAL": shlex.join([sys.executable, "-m", "planecal.cli"]),
        "PYTHON": shlex.quote(sys.executable),
        "OUT": str(tmp_path),
    }
    run = subprocess.run(["bash", str(EXAMPLE / "run.sh")], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    fit = yaml.safe_load((tmp_path / "calibrated.yaml").read_text())["provenance"]["fit"]
    assert fit["status"] == "converged" and fit["touches"] == 60
    assert (
        fit["residual_rms_before"] > 5.0 and fit["residual_rms_after"] < 0.1
    )  # mm: errors found and removed
    positions = (tmp_path / "positions.csv").read_text().splitlines()
    assert positions[0] == "stamp,plane,x_mm,y_mm,z_mm" and len(positions) == 61
    assert "## Provenance" in (tmp_path / "report" / "report.md").read_text()
    assert (tmp_path / "calibrated.urdf").read_text().count("<joint ") >= 9
    assert (tmp_path / "corrections.json").exists()


def test_version_is_the_installed_metadata():
    from importlib.metadata import version

    from planecal import __version__

    assert __version__ == version("planecal")


def test_version_and_simulate_refusals(tmp_path, capsys):
    from planecal import __version__
    from planecal.cli import main as cli

    with pytest.raises(SystemExit) as stop:
        cli(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"planecal {__version__}"
    (tmp_path / "planes.yaml").write_text("planes:\n  X: {normal: [1, 0, 0]}\n")
    assert (
        cli(
            [
                "simulate",
                "puma560-paper",
                "--planes",
                str(tmp_path / "planes.yaml"),
                "--touches",
                "5",
                "-o",
                str(tmp_path / "sim"),
            ]
        )
        == 2
    )
    assert "every plane needs its true normal and offset; X lack(s) them" in capsys.readouterr().err
    assert not (tmp_path / "sim").exists()
