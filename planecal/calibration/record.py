"""What a calibration run produced (:class:`Calibration`): its inputs, the problem solved, the
result and how the model was chosen, which the report, the advice and the diagnostics read; and
what a user does with it: the calibrated robot, its summary, report, robot file and a JSON-ready
mapping (``planecal calibrate`` is a thin layer over these)."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planecal.calibration.map_fit import NoiseLevel
from planecal.models.data import PlaneSet, TouchSet
from planecal.models.errors import InputError
from planecal.models.identifiability import Classification, IdentifiabilityReport, WeakParameter
from planecal.models.kinematics import Robot
from planecal.models.parallel_axes import HayatiJoint
from planecal.models.priors import PriorScales
from planecal.models.problem import Problem
from planecal.solvers import Result, Solver

if TYPE_CHECKING:
    from planecal.calibration.compliance_choice import ComplianceChoice
    from planecal.calibration.evidence import VarianceComponents
    from planecal.calibration.findings import Findings, ParameterRow
    from planecal.calibration.gate import Plausibility
    from planecal.calibration.model_choice import Selection
    from planecal.calibration.second_start import Starts
    from planecal.calibration.weighting import Weighting
    from planecal.models.contacts import Samples

API_COMMAND = "planecal Python API"  # the provenance's command line of a file written from Python


def check_folds(folds) -> None:
    """Refuse a cross-validation that is neither off (0) nor k-fold with k >= 2."""
    integer = isinstance(folds, int | np.integer) and not isinstance(folds, bool)
    if not integer or folds == 1 or folds < 0:
        raise InputError(f"must be 0 (off) or at least 2, got {folds!r}", field="folds")


@dataclass
class Calibration:
    """Everything a calibration run produced, and what a user does with it.

    The inputs (``nominal``: the robot calibrated from, with Hayati's beta where the joints needed
    it), the problem solved, the result, how the model was chosen and its three-way
    identifiability (the classification of the solved problem's directions at ``judged_noise``).
    :attr:`robot` is the calibrated robot; :meth:`summary`, :meth:`report`, :meth:`save` and
    :meth:`to_dict` give what ``planecal calibrate`` prints and writes.  The report's computed
    contents (:meth:`findings`) are computed once per setting and kept.
    """

    nominal: Robot
    planes: PlaneSet
    touches: TouchSet
    problem: Problem
    problem_all: Problem
    identifiability: IdentifiabilityReport
    solver: Solver
    result: Result
    sources: dict[str, str]
    noise: NoiseLevel | None = None  # the noise level a MAP fit weighted its prior with
    selection: Selection | None = (
        None  # the cross-validated choice of the model, where one was made
    )
    plausibility: Plausibility | None = (
        None  # the gate's verdict (failed only with accept_implausible)
    )
    starts: Starts | None = (
        None  # the minima from the nominal and a second start, where both were tried
    )
    hayati: list[HayatiJoint] = field(default_factory=list)  # links switched to Hayati's beta
    weak: list[WeakParameter] = field(default_factory=list)  # held at nominal as weakly identified
    classification: Classification | None = None  # the solved problem's directions, three ways
    judged_noise: NoiseLevel | None = None  # the noise level they were judged at
    prior_scales: PriorScales = field(default_factory=PriorScales)
    # the touch noise and prior scales estimated from the data (restricted maximum likelihood)
    variance_components: VarianceComponents | None = None
    samples: Samples | None = None  # where touches repeat contacts: the samples behind ``touches``
    # whether cross-validation chose joint compliance, where the user asked it to choose
    compliance_choice: ComplianceChoice | None = None
    # whether the default fit was weighted by a noise model its residuals estimate, and why
    weighting: Weighting | None = None
    _findings: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def map_sigma(self) -> float | None:
        """The noise sigma the solved problem's prior was weighted with, where it is a MAP fit."""
        is_map = self.noise is not None and bool(np.any(self.problem.ridge))
        return self.noise.sigma if is_map else None

    @property
    def robot(self) -> Robot:
        """The calibrated robot: :attr:`nominal` with the identified errors, in its convention and
        units (what :meth:`save` writes).

        Examples
        --------
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> calibration.robot.name, calibration.robot.length_unit
        ('puma560-paper', 'mm')
        >>> bool(abs(calibration.robot.a[1] - data.actual.a[1]) < 0.1)  # a2 as the actual robot's
        True
        """
        return self.result.robot

    def findings(self, folds: int = 0, refit: bool = True) -> Findings:
        """The report's computed contents: identified errors with standard deviations, what the
        touches cannot identify and what would fix it, plane residuals before and after, held-out
        residuals and the candidate false triggers (see :func:`.findings.build`).  Computed once
        per (``folds``, ``refit``) and kept.

        Parameters
        ----------
        folds : int
            k-fold cross-validation on held-out touches (k refits); 0: none.
        refit : bool
            Judge the candidate false triggers against refits without them (else in-sample, as
            ``planecal calibrate`` does without ``--report``).

        Returns
        -------
        Findings

        Raises
        ------
        InputError
            ``folds`` is neither 0 nor at least 2.

        Examples
        --------
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> findings = calibration.findings(refit=False)
        >>> bool(findings.after.std() < 0.1 * findings.before.std())
        True
        >>> [direction.text for direction in findings.directions]
        ['d1 + Z offset', 'd3 - d2', 'alpha6']
        """
        from planecal.calibration.findings import build

        check_folds(folds)
        key = (int(folds), bool(refit))
        if key not in self._findings:
            self._findings[key] = build(self, folds=key[0], refit=key[1])
        return self._findings[key]

    def parameters(self) -> list[ParameterRow]:
        """One row per robot parameter: its name, nominal value, identified error and standard
        deviation (NaN where held at nominal) in its display unit, whether it was free and
        identified, and a note saying why not.

        Returns
        -------
        list of ParameterRow

        Examples
        --------
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> row = next(row for row in calibration.parameters() if row.name == "a2")
        >>> row.unit, row.identified, bool(row.std < 0.1)
        ('mm', True, True)
        >>> bool(abs(row.error - data.induced_errors["a2"]) < 0.1)  # the induced error, found
        True
        """
        return self._any_findings(0).parameters

    def summary(self, folds: int = 0, *, refit: bool = False, output=None, report_dir=None) -> str:
        """The text ``planecal calibrate`` prints: the fit, the residuals before and after, the
        held-out error, what was identified and held, candidate false triggers and the
        plausibility verdict; every line at most 100 columns (longer ones continue indented).

        Parameters
        ----------
        folds : int
            k-fold cross-validation of the held-out error; 0 (default): none.
        refit : bool
            Screen the candidate false triggers with refits without them (the command does with
            ``--report``); default in-sample only.
        output, report_dir : path, optional
            Name the calibrated robot file and the report directory written, as the command
            does.

        Returns
        -------
        str

        Raises
        ------
        InputError
            ``folds`` is neither 0 nor at least 2.

        Examples
        --------
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> text = calibration.summary()
        >>> text.startswith("calibrated puma560-paper from 160 touches on 4 planes with lm")
        True
        >>> [line for line in text.splitlines() if line.startswith("  - ")]
        ['  - d1 + Z offset', '  - d3 - d2', '  - alpha6']
        >>> max(len(line) for line in text.splitlines()) <= 100
        True
        """
        from planecal.calibration import report

        return report.summary(self.findings(folds, refit), output=output, report_dir=report_dir)

    def report(self, directory, folds: int | None = None, *, command: str | None = None) -> Path:
        """Write ``report.md`` and its figures (residuals.png, errors.png) into ``directory``, as
        ``planecal calibrate --report DIR`` does: written beside it first and moved into place
        only when complete, ending with the provenance (version, date, ``command``, input hashes,
        fit summary); the candidate false triggers are judged against refits without them.

        Parameters
        ----------
        directory : path
            Created where it does not exist; its report files are replaced.
        folds : int, optional
            k-fold cross-validation on held-out touches; default leave-one-out for small data,
            else :data:`~.evaluation.DEFAULT_FOLDS` folds; 0: none.
        command : str, optional
            The provenance's command line (default: the Python API).

        Returns
        -------
        Path
            The path of ``report.md``.

        Raises
        ------
        InputError
            ``directory`` is empty or a file, or one of its report files is an input file.

        Examples
        --------
        >>> import tempfile
        >>> from pathlib import Path
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = calibration.report(Path(tmp) / "report", folds=0)
        ...     text = path.read_text()
        ...     sorted(p.name for p in path.parent.iterdir())
        ['errors.png', 'report.md', 'residuals.png']
        >>> text.startswith("# Calibration report: puma560-paper")
        True
        """
        from planecal.calibration import report
        from planecal.calibration.evaluation import default_folds
        from planecal.models.files import staged_directory
        from planecal.models.outputs import check_report_directory

        check_report_directory(directory, inputs=self.sources, what="directory")
        folds = default_folds(self.touches)[0] if folds is None else folds
        findings = self.findings(folds, refit=True)
        record = self._provenance(findings, command)
        with staged_directory(directory) as stage:
            report.write(findings, stage, provenance=record)
        return Path(directory) / "report.md"

    def save(self, path, *, folds: int = 0, command: str | None = None) -> Path:
        """Write the calibrated robot file, as ``planecal calibrate -o PATH`` does: the input's
        schema, convention and units, the checks a result accepted anyway failed, and its
        provenance (version, date, ``command``, input hashes and the fit summary, with the model
        choice where one was made), and what ``planecal predict --planes`` needs (``prediction:``:
        the noise estimate with its 95 % interval, each plane's identified normal and offset,
        the covariance of the fitted unknowns; docs/files.md); read it back with
        :func:`planecal.load_robot`.

        Parameters
        ----------
        path : path
            The robot file to write (never one of the input files).
        folds : int
            k-fold cross-validation whose held-out error the fit summary records; 0: none.
        command : str, optional
            The provenance's command line (default: the Python API).

        Returns
        -------
        Path

        Raises
        ------
        InputError
            ``path`` is empty, a directory or one of the input files.

        Examples
        --------
        >>> import tempfile
        >>> from pathlib import Path
        >>> import numpy as np
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     robot = planecal.load_robot(calibration.save(Path(tmp) / "calibrated.yaml"))
        >>> bool(np.allclose(robot.parameters, calibration.robot.parameters))
        True
        """
        from planecal.models.outputs import check_output
        from planecal.models.robots import save_robot

        path = Path(check_output(path, what="path", inputs=self.sources))
        plausibility = self.plausibility
        save_robot(
            self.robot,
            path,
            plausibility=plausibility and plausibility.failed,
            provenance=self._provenance(self._any_findings(folds), command),
            prediction=self._prediction(),
        )
        return path

    def _prediction(self) -> dict | None:
        """The ``prediction:`` block of the calibrated file (:mod:`.prediction`): the noise
        estimate with its interval, each plane's identified pose and the covariance of the
        fitted unknowns; None where the residuals are not touch distances."""
        from planecal.calibration.prediction import from_calibration
        from planecal.calibration.prediction import to_dict as prediction_dict

        model = from_calibration(self)
        return None if model is None else _plain(prediction_dict(model))

    def to_dict(self, folds: int = 0) -> dict[str, Any]:
        """The calibration as plain data (str, int, float, bool, None, lists and dicts: ready for
        ``json.dumps``, NaN and infinities as None), lengths in the robot's unit and angles in
        its angle unit: the fit summary (solver, status, residuals, model choice), the timings,
        every parameter's nominal and calibrated value with its identified error and standard
        deviation, the identifiability counts and every unidentifiable direction (counted as the
        summary and :func:`planecal.identifiability` count them; ``fitted``: the fitted set's
        own), the Hayati links, the plausibility verdict, the noise levels and the variance
        components estimated from the touches (None where none were), the sources, the
        ``samples`` behind the touches where they repeat contacts (else None) and the
        ``prediction`` block :meth:`save` writes (None for residuals that are not distances).

        Parameters
        ----------
        folds : int
            k-fold cross-validation whose held-out error the fit summary records; 0: none.

        Returns
        -------
        dict

        Raises
        ------
        InputError
            ``folds`` is neither 0 nor at least 2.

        Examples
        --------
        >>> import json
        >>> import planecal
        >>> from planecal.models.simulate import paper_spec, simulate
        >>> data = simulate(paper_spec(gauge=True, seed=0))
        >>> calibration = planecal.calibrate(data.nominal, data.planes, data.touches)
        >>> record = json.loads(json.dumps(calibration.to_dict()))
        >>> counts = record["identifiability"]
        >>> record["status"], counts["identified"], counts["weak"], counts["unidentifiable"]
        ('converged', 21, 0, 3)
        >>> counts["unidentifiable_directions"]
        ['d1 + Z offset', 'd3 - d2', 'alpha6']
        >>> f"identified 21 of the {counts['robot_parameters']} " in calibration.summary()
        True
        """
        from planecal.calibration.provenance import fit_summary
        from planecal.models.parallel_axes import twist_threshold

        findings = self._any_findings(folds)
        r, ident, cls = self.result, self.identifiability, self.classification
        record = fit_summary(findings)
        record["angle_unit"] = self.nominal.angle_unit
        record["robot"] = self.nominal.name
        record["convention"] = self.nominal.convention
        record["message"] = " ".join(r.message.split())
        record["cost"] = r.cost
        record["timings"] = {"setup_s": r.setup_time, "solve_s": r.solve_time}
        record["parameters"] = [
            {
                "name": row.name,
                "unit": row.unit,
                "nominal": row.nominal,
                "calibrated": row.nominal + row.error,
                "error": row.error,
                "std": row.std,
                "free": row.free,
                "identified": row.identified,
                "note": row.note,
            }
            for row in findings.parameters
        ]
        record["residual_sigma"] = findings.sigma
        counted = findings.three_way  # as the summary and ``planecal identifiability`` count
        record["identifiability"] = {
            "robot_parameters": counted.n_parameters,
            "identified": counted.n_identified,
            "weak": counted.n_weak,
            "unidentifiable": counted.n_unidentifiable,
            "weak_directions": [{"direction": w.direction, "sigma": w.sigma} for w in counted.weak],
            "unidentifiable_directions": [d.text for d in findings.directions],
            "judged_noise": findings.three_way_noise,
            "free": self.problem.n_params,
            "fitted": None
            if cls is None
            else {
                "identified": cls.n_identified,
                "weak": len(cls.weak),
                "unidentifiable": cls.n_unidentifiable,
                "judged_noise": _noise_level(self.judged_noise),
            },
            "under_prior": self.map_sigma is not None,
            "held_at_nominal": [row.name for row in findings.parameters if not row.free],
            "weakly_identified_held": [dataclasses.asdict(w) for w in self.weak],
            "rank": ident.rank,
            "unknowns": ident.n_unknowns,
            "condition_number": ident.condition_number,
            "length_scale_observable": ident.scale_observable,
            "hayati": [joint.describe(twist_threshold(self.prior_scales)) for joint in self.hayati],
        }
        p = self.plausibility
        record["plausibility"] = (
            None
            if p is None
            else {
                "passed": p.passed,
                "failed": p.failed,
                **{
                    f.name: getattr(p, f.name)
                    for f in dataclasses.fields(p)
                    if f.name != "findings"
                },
            }
        )
        record["map_noise"] = _noise_level(self.noise) if self.map_sigma is not None else None
        record["noise_model"] = (
            None if self.problem.noise is None else dataclasses.asdict(self.problem.noise)
        )
        record["model_choice"] = _selection(self.selection)
        record["weighting"] = None if self.weighting is None else self.weighting.to_dict()
        record["compliance_choice"] = (
            None if self.compliance_choice is None else self.compliance_choice.to_dict()
        )
        record["starts"] = None if self.starts is None else dataclasses.asdict(self.starts)
        record["sources"] = dict(self.sources)
        vc = self.variance_components
        record["variance_components"] = None if vc is None else vc.to_dict()
        record["samples"] = (
            None
            if self.samples is None
            else {
                "touches": int(self.samples.counts.sum()),
                "contacts": len(self.samples.counts),
                "sample_sigma": self.samples.sigma,
                "dof": self.samples.dof,
            }
        )
        record["prediction"] = self._prediction()
        return _plain(record)

    def __repr__(self) -> str:
        """One line: the robot, the data, the fit and the gate's verdict (not the arrays)."""
        r, p = self.result, self.plausibility
        verdict = "" if p is None else "; plausible" if p.passed else "; IMPLAUSIBLE, accepted"
        return (
            f"Calibration({self.nominal.name!r} from {len(self.touches)} touches on "
            f"{len(self.touches.plane_labels)} planes: {r.solver} ({self.problem.formulation}) "
            f"{r.status.value} in {r.iterations} iterations, {self.problem.n_params} of "
            f"{len(self.nominal.parameter_names)} parameters fitted{verdict})"
        )

    def _any_findings(self, folds: int) -> Findings:
        """Findings with ``folds`` folds, refitted or not: those kept where there are (the fit
        summary and the parameter rows read no screening), else the in-sample ones."""
        for refit in (True, False):
            if (folds, refit) in self._findings:
                return self._findings[(folds, refit)]
        return self.findings(folds, refit=False)

    def _provenance(self, findings: Findings, command: str | None) -> dict:
        from planecal.calibration.provenance import fit_summary, provenance

        return provenance(command or API_COMMAND, self.sources, fit=fit_summary(findings))


def _noise_level(level: NoiseLevel | None) -> dict | None:
    return None if level is None else dataclasses.asdict(level)


def _selection(selection: Selection | None) -> dict | None:
    """The cross-validated choice of the model: the scheme, the chosen candidate (None: nothing
    could be held out), every candidate's held-out RMS, whether the chosen one's gain over the
    nominal model is significant (None: the nominal model won), the note and, per candidate, why
    its refits failed."""
    if selection is None:
        return None
    gain = selection.gain
    return {
        "scheme": selection.scheme,
        "chosen": None if selection.chosen is None else selection.names[selection.chosen],
        "held_out_touches": selection.n_held,
        "held_out_rms": dict(zip(selection.names, selection.held_rms, strict=True)),
        "gain_significant": None if gain is None else gain.significant,
        "note": selection.note,
        "failures": list(selection.failures),
    }


def _plain(value):
    """``value`` with numpy scalars and arrays, tuples, paths and non-finite floats made JSON's
    own."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_plain(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value
