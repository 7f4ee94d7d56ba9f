"""The calibration report written: :func:`summary` prints the :class:`~.findings.Findings`
short, :func:`write` writes ``report.md`` and its PNG figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from planecal.calibration.findings import OUTLIER_SIGMAS, Findings
from planecal.models.files import ANGLE_UNITS, write_atomically
from planecal.models.formatting import format_number, wrapped
from planecal.models.identifiability import SHOWN_DIRECTIONS, listed, unidentifiable_heading
from planecal.models.numerics import MAD_TO_SIGMA, rms
from planecal.models.parallel_axes import twist_threshold


def summary(findings: Findings, output=None, report_dir=None) -> str:
    c, u = findings.calibration, findings.unit
    r = c.result
    lines = [
        f"calibrated {c.robot.name} from {len(c.touches)} touches on "
        f"{len(c.touches.plane_labels)} planes with {r.solver} ({c.problem.formulation}): "
        f"{r.status.value} in {r.iterations} iterations, "
        f"setup {format_number(r.setup_time, 3)} s, solve {format_number(r.solve_time, 3)} s",
        f"plane residual RMS {format_number(rms(findings.before))} -> "
        f"{format_number(rms(findings.after))} {u} "
        f"(max {format_number(np.abs(findings.before).max())} -> "
        f"{format_number(np.abs(findings.after).max())} {u})",
    ]
    lines += model_lines(findings) + [held_out_line(findings)]
    lines += [f"Hayati: {joint.describe(twist_threshold(c.prior_scales))}" for joint in c.hayati]
    if c.problem.noise is not None:
        lines.append(
            f"weighted by the noise model ({c.problem.noise.describe()})"
            + (
                ""
                if c.map_sigma is not None
                else f"; residual sigma {format_number(findings.sigma)} of the model's (about 1 "
                "when the model fits)"
            )
        )
    lines.append(
        f"{identified_text(findings)}; length scale "
        f"{'observable' if findings.three_way.scale_observable else 'NOT observable'}"
    )
    lines.append(fitted_text(findings))
    lines += direction_lines(findings, SHOWN_DIRECTIONS, report_dir)
    lines += weak_texts(findings, SHOWN_DIRECTIONS)
    held = [row.name for row in findings.parameters if not row.free]
    if held:
        lines.append(f"held at nominal: {', '.join(held)}")
    outliers = findings.suspects[: int(findings.flagged.sum())]
    if len(outliers) and not findings.refitted:
        lines.append(
            f"{len(outliers)} touch(es) lie more than {format_number(OUTLIER_SIGMAS)} robust "
            "sigmas off their plane in this fit: `report` screens them for false triggers "
            "(refitting without them) and lists them"
        )
    elif len(outliers):
        lines.append(
            "candidate false triggers (CSV line: residual against a refit without them): "
            + ", ".join(
                f"{findings.lines[i]}: {format_number(findings.screened[i])} {u}" for i in outliers
            )
        )
    lines.append(plausibility_line(c.plausibility, u))
    if output:
        lines.append(f"wrote the calibrated robot to {output}")
    if report_dir:
        lines.append(f"wrote the report to {Path(report_dir) / 'report.md'}")
    return "\n".join(wrapped(lines))


def identified_text(findings: Findings) -> str:
    """How many of the robot parameters' directions the touches identify, weakly identify and
    cannot identify, counted as ``planecal identifiability`` counts them (the robot as given,
    every parameter free, plane unknowns eliminated: :func:`.findings.three_way`), so the two
    agree on the same files and the unidentifiable count is that of the directions listed."""
    return findings.three_way.counts_text()


def fitted_text(findings: Findings) -> str:
    """What was fitted: how many of the robot's parameters (Hayati's beta among them, where
    added) and how (under the MAP prior, with a ridge, a minimal identifiable set), and the
    fitted directions that are not identified where there are (their values arbitrary, or set by
    the ridge)."""
    c = findings.calibration
    k, n, cls = c.problem.n_params, len(c.problem.parameter_names), c.classification
    betas = [f"beta{joint.row}" for joint in c.hayati if joint.added_beta]
    fitted = f"fitted {k} of the {n} parameters" + (
        f" (with Hayati's {', '.join(betas)})" if betas else ""
    )
    if c.map_sigma is not None:
        return (
            f"{fitted} under the prior (MAP): it damps the weakly identified directions and sets "
            "the unidentifiable ones"
        )
    if k == 0:
        return "fitted no parameter: the nominal model"
    ridge = bool(np.any(c.problem.ridge[: c.problem.n_params]))
    minimal = set(c.identifiability.minimal_set)
    free = set(c.problem.free_names)
    how = (
        " with a ridge"
        if ridge
        else ", a minimal identifiable set"
        if free == minimal
        else f", a minimal identifiable set less {len(c.weak)} weakly identified"
        if c.weak and free == minimal - {w.name for w in c.weak}
        else ""
    )
    text = f"{fitted}{how}"
    if cls is not None and cls.n_unidentifiable:
        text += (
            f": {cls.n_unidentifiable} of their directions unidentifiable "
            f"({'set by the ridge' if ridge else 'their values arbitrary'})"
        )
    return text


def direction_lines(findings: Findings, shown: int | None = None, report_dir=None) -> list[str]:
    """The directions the touches cannot identify, the largest tip effect first; with ``shown``,
    at most that many, each by its largest terms, then how many more and where all are listed."""
    if not findings.directions:
        return []
    where = (
        f"{Path(report_dir) / 'report.md'} lists them all"
        if report_dir
        else "the report lists them all"
    )
    return [
        f"{unidentifiable_heading(findings.three_way)}, the largest tip motion first:",
        *listed([d.text for d in findings.directions], shown, more=where),
    ]


def weak_texts(findings: Findings, shown: int | None = None) -> list[str]:
    """The weakly identified parameters the fit held at nominal, each with its predicted standard
    deviation and the prior scale it exceeds, and the weakly identified directions that
    :func:`identified_text` counts (with ``shown``, at most that many listed, each by its largest
    terms)."""
    c = findings.calibration
    rows = {p.name: p for p in findings.parameters}
    lines = []
    if c.weak:
        lines.append(
            f"weakly identified (predicted std above the prior scale at noise sigma "
            f"{format_number(c.judged_noise.sigma)} {findings.unit}), held at nominal: "
            + ", ".join(
                f"{w.name} (std {format_number(w.sigma * _display(rows[w.name], c))} > prior "
                f"{format_number(w.prior * _display(rows[w.name], c))} {rows[w.name].unit})"
                for w in c.weak
            )
        )
    weak = findings.three_way.weak
    if weak:
        fitted_weak = c.classification is not None and c.classification.weak
        trust = (
            "damped by the prior"
            if c.map_sigma is not None
            else f"{len(fitted_weak)} weak in the fitted set, not to be trusted"
            if fitted_weak
            else "none weak in the fitted set"
        )
        unit = "noise-model sigma" if c.problem.noise is not None else findings.unit
        lines.append(
            f"{len(weak)} weakly identified direction{'' if len(weak) == 1 else 's'} (std in prior "
            f"scales, at noise sigma {format_number(findings.three_way.noise)} {unit}); {trust}:"
        )
        lines += listed(
            [w.direction for w in weak],
            shown,
            [f" ({format_number(w.sigma)})" for w in weak],
            more="the report lists them all",
        )
    return lines


def _display(row, c) -> float:
    """Factor from the robot's internal unit of ``row``'s parameter (length unit or rad) to its
    display unit."""
    return 1.0 if row.unit == c.robot.length_unit else 1.0 / ANGLE_UNITS[c.robot.angle_unit]


def plausibility_line(plausibility, unit: str) -> str:
    """What the plausibility gate judged, or, for a result accepted anyway, what it failed."""
    p = plausibility
    if not p.passed:
        return "IMPLAUSIBLE, kept with `accept_implausible=True`: " + "; ".join(p.failed)
    if p.whitened and np.isnan(p.residual_limit):
        residual = (
            f"weighted residual RMS {format_number(p.residual_rms)} sigma (not judged: the noise "
            "model is estimated from the unweighted fit's residuals, so an error the model lacks "
            "cannot show there; declare the noise model, or record each contact several times "
            "with a marker column, to test the fit"
        )
    elif p.whitened:
        residual = (
            f"weighted residual RMS {format_number(p.residual_rms)} sigma (limit "
            f"{format_number(p.residual_limit)} for the declared noise model"
        )
    elif np.isnan(p.residual_limit):
        residual = (
            f"residual RMS {format_number(p.residual_rms)} {unit} (not judged: the "
            f"{format_number(p.noise)} {unit} touch noise is estimated from it, {p.noise_source}, "
            "so an error the model lacks cannot show there; declare `noise`, or record each "
            "contact several times with a marker column, to test the fit"
        )
    else:
        residual = (
            f"residual RMS {format_number(p.residual_rms)} {unit} (limit "
            f"{format_number(p.residual_limit)} {unit} for {format_number(p.noise)} {unit} touch "
            "noise, "
            f"{'declared' if p.noise_declared else p.noise_source or 'default'}"
        )
    return (
        f"plausible: identified errors within {format_number(p.largest_prior_ratio, 3)} prior "
        "standard deviations "
        f"(limit {format_number(p.prior_limit, 3)}), size x{format_number(p.size, 6)}, {residual}"
        + (
            f"; {p.outliers} outliers set apart, judged on a refit without them"
            if p.outliers
            else ""
        )
        + ")"
    )


def model_lines(findings: Findings) -> list[str]:
    """How the model was chosen (cross-validation), the touch noise and prior scales estimated from
    the data, the noise level its prior was weighted with and the minima of a second start."""
    c, u = findings.calibration, findings.unit
    lines = [c.selection.describe(u)] if c.selection is not None else []
    if c.compliance_choice is not None:
        lines.append(c.compliance_choice.describe(u))
    if c.weighting is not None:
        lines.append(c.weighting.describe())
    if c.samples is not None:
        lines.append(c.samples.describe(u) + "; each contact is one touch, its samples' mean")
    if c.variance_components is not None:
        lines.append(c.variance_components.describe())
    if c.map_sigma is not None:
        lines.append(f"MAP prior weighted with {c.noise.describe(u)}")
    if c.starts is not None:
        lines.append(c.starts.describe())
    return lines


def held_out_line(findings: Findings) -> str:
    """The held-out error measured (before -> after), or why none was."""
    c, u, cv = findings.calibration, findings.unit, findings.cv
    if cv is not None:
        ok = ~np.isnan(cv.held_after)
        if ok.any():
            return (
                f"cross-validated ({len(cv.folds)} folds) held-out RMS "
                f"{format_number(cv.rms_before)} -> "
                f"{format_number(cv.rms_after)} {u} ({int(ok.sum())} of {len(ok)} touches held out)"
            )
        reasons = "; ".join(dict.fromkeys(f.status for f in cv.folds)) or "no fold"
        return (
            f"held-out error not measured: every one of the {len(cv.folds)} cross-validation "
            f"folds was {reasons}"
        )
    if c.selection is not None and c.selection.chosen is not None:
        chosen = c.selection.held_rms[c.selection.chosen]
        gain = c.selection.gain
        return (
            f"held-out RMS {format_number(c.selection.held_rms[0])} -> {format_number(chosen)} {u} "
            f"(nominal -> chosen model, {c.selection.scheme}"
            + (", not significant" if gain is not None and not gain.significant else "")
            + ")"
        )
    return (
        f"held-out error not measured: {c.problem.n_residuals} residuals for "
        f"{c.problem.n_unknowns} unknowns are enough data to fit without choosing the model by "
        "cross-validation; `report` or `folds=K` measures it"
    )


def _row(*cells) -> str:
    """A Markdown table row, each number formatted by :func:`format_number`."""
    return "| " + " | ".join(map(format_number, cells)) + " |"


def _source(c, role: str) -> str:
    """Where the calibration's ``role`` input came from: its file, or that it was given in
    memory."""
    return f"`{c.sources[role]}`" if role in c.sources else "given in memory"


def _markdown(findings: Findings, figures: list[str]) -> str:
    c, u = findings.calibration, findings.unit
    r, problem, counted = c.result, c.problem, findings.three_way
    out = [
        f"# Calibration report: {c.robot.name}",
        "",
        f"- robot: {_source(c, 'robot')} ({c.robot.convention}, {c.robot.n_joints} joints, "
        f"{len(problem.parameter_names)} parameters)",
        f"- touches: {_source(c, 'touches')}, {len(c.touches)} on planes "
        + ", ".join(
            f"{label} ({int((c.touches.labels == label).sum())})"
            for label in c.touches.plane_labels
        ),
        f"- planes: {_source(c, 'planes')}"
        + (
            ", gauges: "
            + ", ".join(f"{g.first}-{g.second} {g.distance:g} {u}" for g in c.planes.gauges)
            if c.planes.gauges
            else ""
        ),
        f"- formulation: {problem.formulation}; ridge: "
        f"{format_number(problem.ridge[: problem.n_params].max())}",
        "",
        "## Back-end",
        "",
        "| back-end | status | iterations | setup (s) | solve (s) | cost | message |",
        "|---|---|---|---|---|---|---|",
        _row(
            r.solver,
            r.status.value,
            r.iterations,
            r.setup_time,
            r.solve_time,
            r.cost,
            " ".join(r.message.split()),
        ),
        "",
        *_model_section(findings),
        "## Plane residuals",
        "",
        f"Signed distance ({u}) of each touch's tip from its plane, the planes fitted to the "
        "touches with the nominal model (before) and with the calibrated one (after), "
        + (
            "holding the planes file's known normals, offsets and gauges"
            if problem.formulation_rule.uses_plane_poses
            else f"each fitted freely ({problem.formulation} uses no plane pose from the planes "
            "file)"
        )
        + ".",
        "",
        "| plane | touches | RMS before | max before | RMS after | max after |",
        "|---|---|---|---|---|---|",
    ]
    for label in [*c.touches.plane_labels, None]:
        rows = np.ones(len(c.touches), bool) if label is None else c.touches.labels == label
        b, a = findings.before[rows], findings.after[rows]
        out.append(
            _row(
                label or "**all**",
                int(rows.sum()),
                rms(b),
                np.abs(b).max(),
                rms(a),
                np.abs(a).max(),
            )
        )
    out += ["", "## Cross-validated residuals on held-out touches", ""]
    if findings.cv is None:
        out.append(f"Not computed (`folds=0`): {held_out_line(findings)}.")
    else:
        cv = findings.cv
        out += [
            f"{len(cv.folds)}-fold, stratified by plane: each fold's touches are held out, the "
            "robot is refitted on the rest, and the held-out touches are measured against the "
            "planes fitted to the training touches. An in-sample fit can look good while poorly "
            "determined directions fit the noise; held-out touches show it (the exact null "
            "directions under Identifiability move no touch on these planes and show in "
            f"neither). Held-out RMS: before {format_number(cv.rms_before)} {u}, after "
            f"{format_number(cv.rms_after)} {u} (in-sample after: "
            f"{format_number(rms(findings.after))} {u}).",
            "",
            held_out_line(findings) + ".",
            "",
            f"| fold | training | held out | status | time (s) | RMS before ({u}) "
            f"| RMS after ({u}) |",
            "|---|---|---|---|---|---|---|",
        ]
        out += [
            _row(
                k + 1,
                f.n_train,
                f.n_held,
                f.status,
                format_number(f.time, 3),
                f.rms_before,
                f.rms_after,
            )
            for k, f in enumerate(cv.folds)
        ]
    out += [
        "",
        "## Identified parameter errors",
        "",
        (
            f"Standard deviations of the MAP posterior sigma^2 (J'J+L)^-1 at the solution, sigma = "
            f"{format_number(findings.sigma)} ({c.noise.source}). "
            if c.map_sigma is not None
            else "Standard deviations from sigma^2 (J'J)^-1 at the solution (with the ridge: the "
            "sandwich (J'J+L)^-1 J'J (J'J+L)^-1), residual sigma = "
            f"{format_number(findings.sigma)} ({format_number(findings.dof)} degrees of freedom). "
        )
        + "They assume independent residuals"
        + (
            " (consecutive differences are correlated, so read them as indicative)"
            if not problem.formulation.endswith("point-to-plane")
            else ""
        )
        + ".",
        "",
        "| parameter | nominal | identified error | std | unit | |",
        "|---|---|---|---|---|---|",
    ]
    out += [
        _row(p.name, format_number(p.nominal, 6), format_number(p.error, 6), p.std, p.unit, p.note)
        for p in findings.parameters
    ]
    out += [
        "",
        "## Identifiability",
        "",
        f"Analysis of the robot as given with every parameter free: numerical rank {counted.rank} "
        f"of {counted.n_unknowns} unknowns, condition number "
        f"{format_number(counted.condition_number)}; length scale "
        f"{'observable' if counted.scale_observable else '**not observable**'}. Robot block "
        f"(plane unknowns eliminated): rank {counted.parameter_rank} of {counted.n_parameters} "
        "parameters.",
        "",
    ]
    if findings.directions:
        out += [
            f"What the touches cannot identify ({unidentifiable_heading(findings.three_way)}), "
            "the largest tip motion first (the RMS displacement of the tip over the workspace for "
            "one prior scale along the direction: how much predictions away from these touches "
            "depend on it), and what would fix it:",
            "",
        ]
        out += [
            f"- **{d.text}** (tip motion {format_number(d.tip_effect)} {u}): {d.advice}"
            for d in findings.directions
        ]
    else:
        out.append("Every parameter is identifiable from these touches.")
    scales = c.prior_scales
    out += [
        "",
        "Three-way, "
        + (
            f"at the {findings.three_way_noise}"
            if counted.noise is not None
            else f"weak directions not judged ({findings.three_way_noise})"
        )
        + ", against the prior scales "
        f"(length {format_number(scales.length)} mm, angle {format_number(scales.angle)} rad, tool "
        f"{format_number(scales.tool)} mm): {identified_text(findings)}; {fitted_text(findings)}. "
        "A direction whose predicted standard deviation exceeds its prior scale is weakly "
        "identified: the touches say less about it than the prior, so the default free set holds "
        "it at nominal.",
        "",
    ]
    out += [line if line.startswith(" ") else f"- {line}" for line in weak_texts(findings)]
    out += [f"- Hayati: {joint.describe(twist_threshold(scales))}." for joint in c.hayati]
    out += [
        "",
        "## Touches with the largest residuals",
        "",
        f"Candidate false triggers: touches more than {format_number(OUTLIER_SIGMAS)} robust "
        f"sigmas ({MAD_TO_SIGMA} MAD) off their plane, judged {findings.judged} (a least-squares "
        "fit spreads a false trigger over the other touches and can hide a second one); robust "
        f"sigma of the rest: {format_number(findings.robust_sigma)} {u}. "
        + (
            f"{int(findings.flagged.sum())} flagged: check them, remove them from the touches file "
            "and recalibrate, or use `solver='huber'`."
            if findings.flagged.any()
            else "None flagged."
        ),
        "",
        f"| CSV line | plane | before ({u}) | after ({u}) | held out ({u}) "
        f"| without candidates ({u}) | robust z | |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i in findings.suspects:
        held = findings.cv.held_after[i] if findings.cv is not None else np.nan
        z = (
            abs(findings.screened[i]) / findings.robust_sigma
            if findings.robust_sigma > 0
            else np.inf
        )
        out.append(
            _row(
                findings.lines[i],
                c.touches.labels[i],
                findings.before[i],
                findings.after[i],
                held,
                findings.screened[i],
                format_number(z, 3),
                "candidate false trigger" if findings.flagged[i] else "",
            )
        )
    out += ["", "## Figures", ""] + [f"![{name}]({name})" for name in figures]
    return "\n".join(out) + "\n"


def _model_section(findings: Findings) -> list[str]:
    """The cross-validated choice of the model, the prior's weighting and the second start, where
    there were."""
    c = findings.calibration
    lines = model_lines(findings)
    if not lines:
        return []
    out = ["## Model", ""] + [f"- {line}" for line in lines] + [""]
    if c.selection is not None and c.selection.chosen is not None:
        out += [f"| candidate | held-out RMS ({findings.unit}) | |", "|---|---|---|"]
        out += [
            _row(name, value, "chosen" if k == c.selection.chosen else "")
            for k, (name, value) in enumerate(
                zip(c.selection.names, c.selection.held_rms, strict=True)
            )
        ] + [""]
    if c.variance_components is not None:
        out += (
            [
                "| component | estimate | 95 % interval | |",
                "|---|---|---|---|",
            ]
            + [
                _row(
                    comp.name,
                    f"{format_number(comp.value)} {comp.unit}",
                    f"{format_number(comp.low)} to {format_number(comp.high)}"
                    if comp.identified
                    else "",
                    comp.chosen_by or "declared"
                    if comp.declared or comp.chosen_by
                    else "estimated"
                    if comp.identified
                    else "not identified: declared or default value kept",
                )
                for comp in (c.variance_components.noise, *c.variance_components.scales)
            ]
            + [""]
        )
    return out


def write(findings: Findings, directory, provenance: dict | None = None) -> Path:
    """Write ``report.md`` and its figures into ``directory``, ending with ``provenance`` (what
    produced it) where given; returns the report's path."""
    from matplotlib import rc_context

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with rc_context(
        {"text.parse_math": False}
    ):  # names from the user's files are drawn as written, not as TeX
        figures = [
            _residual_figure(findings, d / "residuals.png"),
            _error_figure(findings, d / "errors.png"),
        ]
    path = d / "report.md"
    text = _markdown(findings, figures)
    if provenance:
        text += (
            "\n## Provenance\n\n```yaml\n" + yaml.safe_dump(provenance, sort_keys=False) + "```\n"
        )
    write_atomically(path, text)
    return path


# -- figures --------------------------------------------------------------------------------------


def _residual_figure(findings: Findings, path: Path) -> str:
    """Residual per touch (x: CSV line) before, after and held out, coloured by plane."""
    from matplotlib.figure import Figure

    c, u = findings.calibration, findings.unit
    panels = [
        ("before: nominal model", findings.before),
        ("after: calibrated model (in-sample)", findings.after),
    ]
    if findings.cv is not None and not np.isnan(findings.cv.rms_after):
        panels.append(
            (
                f"after, held out ({len(findings.cv.folds)}-fold cross-validation)",
                findings.cv.held_after,
            )
        )
    fig = Figure(figsize=(10, 2.6 * len(panels) + 0.6), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    lines = findings.lines
    for ax, (title, values) in zip(axes, panels, strict=True):
        for label in c.touches.plane_labels:
            rows = c.touches.labels == label
            ax.plot(lines[rows], values[rows], "o", ms=4, label=f"plane {label}")
        ax.axhline(0.0, color="0.5", lw=0.8)
        rms_text = format_number(rms(values[~np.isnan(values)]), 3)
        ax.set_title(f"{title}: RMS {rms_text} {u}", fontsize=10, loc="left")
        ax.set_ylabel(f"residual ({u})")
        ax.grid(alpha=0.3)
    outliers = np.flatnonzero(findings.flagged)
    if len(outliers):
        axes[1].margins(y=0.15)  # room for the labels
    for k, i in enumerate(outliers):
        axes[1].plot(lines[i], findings.after[i], "o", ms=10, mfc="none", mec="red")
        axes[1].annotate(
            f"line {lines[i]}",
            (lines[i], findings.after[i]),
            textcoords="offset points",
            xytext=(6, 6 if k % 2 else -12),
            fontsize=8,
            color="red",
        )
    axes[0].legend(loc="upper right", fontsize=8, ncols=min(4, len(c.touches.plane_labels)))
    axes[-1].set_xlabel(
        "CSV line of the touch"
        + ("  (red circles: candidate false triggers)" if len(outliers) else "")
    )
    fig.suptitle(
        f"{c.robot.name}: signed distance of each touch from its fitted plane", fontsize=11
    )
    fig.savefig(path, dpi=110)
    return path.name


def _error_figure(findings: Findings, path: Path) -> str:
    """Identified error per parameter with +-2 sigma bars; lengths and angles in their own panel."""
    from matplotlib.figure import Figure

    c = findings.calibration
    groups = [
        [p for p in findings.parameters if p.unit == unit]
        for unit in (c.robot.length_unit, c.robot.angle_unit)
    ]
    groups = [g for g in groups if g]
    fig = Figure(
        figsize=(max(6.0, 0.42 * len(findings.parameters) + 2), 3.2 * len(groups)),
        layout="constrained",
    )
    axes = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
    for ax, group in zip(axes, groups, strict=True):
        x = np.arange(len(group))
        free = np.array([p.free for p in group])
        good = free & np.array([p.identified for p in group])
        err = np.array([p.error for p in group])
        bars = np.array([2 * p.std if np.isfinite(p.std) else 0.0 for p in group])
        ax.errorbar(
            x[good],
            err[good],
            yerr=bars[good],
            fmt="o",
            ms=5,
            capsize=4,
            color="C0",
            label="identified error (bars: ±2σ)",
        )
        if (free & ~good).any():
            ax.errorbar(
                x[free & ~good],
                err[free & ~good],
                yerr=bars[free & ~good],
                fmt="^",
                ms=7,
                capsize=4,
                color="C1",
                label="free but not identified (arbitrary or weak)",
            )
        if (~free).any():
            ax.plot(x[~free], err[~free], "x", ms=7, color="0.5", label="held at nominal")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xticks(x, [p.name for p in group], rotation=60, fontsize=8)
        for tick, is_good in zip(ax.get_xticklabels(), good, strict=False):
            tick.set_color("black" if is_good else "0.55")
        ax.set_ylabel(f"error ({group[0].unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(
        f"{c.robot.name}: identified parameter errors ({c.result.solver}, {c.problem.formulation})",
        fontsize=11,
    )
    fig.savefig(path, dpi=110)
    return path.name
