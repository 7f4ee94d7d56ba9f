"""What produced a file: planecal's version, the date, the command line, the SHA-256 of every
input file and, for a calibration, the fit summary.  Calibrated robot files, reports and exports
carry it so that a result can be traced back to its data."""

from __future__ import annotations

import hashlib
from datetime import UTC, datetime
from pathlib import Path

from planecal._version import VERSION


def planecal_version() -> str:
    """planecal's version, as its package metadata has it (both read :mod:`planecal._version`)."""
    return VERSION


def file_hash(path) -> str | None:
    """``sha256:<hex>`` of a file's bytes, or None for a built-in name that is not a file."""
    path = Path(path)
    if not path.is_file():
        return None
    return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest()


def fit_summary(findings) -> dict:
    """The fit in a few numbers (a :class:`~.diagnostics.Findings`), lengths in the robot's unit."""
    from planecal.models.numerics import rms

    c = findings.calibration
    r = c.result
    summary = {
        "solver": r.solver,
        "formulation": c.problem.formulation,
        "status": r.status.value,
        "iterations": int(r.iterations),
        "touches": len(c.touches),
        "planes": len(c.touches.plane_labels),
        "free_parameters": list(c.problem.free_names),
        "length_unit": findings.unit,
        "residual_rms_before": float(rms(findings.before)),
        "residual_rms_after": float(rms(findings.after)),
        "length_scale_observable": bool(c.identifiability.scale_observable),
    }
    if findings.cv is not None:
        summary["held_out_rms_before"] = float(findings.cv.rms_before)
        summary["held_out_rms_after"] = float(findings.cv.rms_after)
    if c.variance_components is not None:
        summary["variance_components"] = c.variance_components.to_dict()
    choice = c.selection
    if (
        choice is not None and choice.chosen is not None
    ):  # small data: the model cross-validation chose
        summary["model_choice"] = {
            "scheme": choice.scheme,
            "chosen": choice.names[choice.chosen],
            "held_out_touches": int(choice.n_held),
            "held_out_rms": {n: float(v) for n, v in zip(choice.names, choice.held_rms)},
        }
        if (
            choice.gain is not None
        ):  # a fitted model won: whether its gain over nominal is significant
            summary["model_choice"]["gain_significant"] = bool(choice.gain.significant)
    return summary


def provenance(command: str, inputs: dict[str, str], fit: dict | None = None) -> dict:
    """The provenance mapping: ``command`` the command line, ``inputs`` a role (robot, touches,
    planes, urdf) -> path mapping, ``fit`` the fit summary of a calibration."""
    record = {
        "planecal": planecal_version(),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": command,
        "inputs": {
            role: {"path": str(path), "hash": file_hash(path) or "built-in"}
            for role, path in inputs.items()
        },
    }
    if fit:
        record["fit"] = fit
    return record
