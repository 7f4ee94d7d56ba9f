"""Comparison tables from ``runs.csv`` (pandas), written as Markdown, CSV and LaTeX.

Per setting and back-end: ``accuracy`` (parameter, position and plane errors and the statistical
efficiency against the Cramér–Rao bound), ``efficiency`` (the bound against the analytic and
Monte-Carlo mean squared error), ``noise`` (position error and failure rate against the noise
axis), ``runtime`` (setup, solve, iterations), ``parameters`` (the paper's Table 2 analogue) and
``table3`` (the paper's Table 3 beside its own numbers).  Only the setting columns that vary are
shown; medians are over converged rows.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from planecal.experiments.metrics import AXES, TABLE3_STAGES, TABLE3_STATS
from planecal.experiments.runs import CONVERGED, SETTING_COLUMNS, SKIPPED
from planecal.experiments.schema import Config
from planecal.models.compliance import COMPLIANCE_UNIT
from planecal.models.files import write_atomically
from planecal.models.formatting import format_column, format_number
from planecal.solvers import DEFAULT_SOLVER

# A setting is noise-free where its Cramér–Rao trace is below this fraction of the squared induced
# error (identifiable part): the error left is then model error, and an efficiency is meaningless.
NOISE_FREE = 1e-12
# Zhong & Lewis (1995) Table 3, mm, on 40 test touches per plane of their PUMA 560 experiment.
PAPER_TABLE3 = {
    "before": {
        "avg": (1.210, 4.545, 1.313),
        "stdev": (0.196, 0.737, 0.213),
        "max": (2.662, 5.357, 3.250),
    },
    "after": {
        "avg": (0.198, 0.175, 0.210),
        "stdev": (0.032, 0.028, 0.034),
        "max": (0.579, 0.361, 0.525),
    },
}
PAPER_LABEL = "paper (Zhong & Lewis 1995, experiment)"


@dataclass
class Table:
    name: str
    title: str
    frame: pd.DataFrame
    note: str = ""


# -- formatting ---------------------------------------------------------------------------------


def _cells(
    frame: pd.DataFrame, escape=lambda text: text
) -> tuple[list[str], list[list[str]], list[bool]]:
    header = [escape(str(c)) for c in frame.columns]
    columns = [format_column(frame[c].tolist()) for c in frame.columns]
    rows = [[escape(column[i]) for column in columns] for i in range(len(frame))]
    numeric = [pd.api.types.is_numeric_dtype(frame[c]) for c in frame.columns]
    return header, rows, numeric


def markdown(frame: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table, numbers right-aligned, columns padded to line up."""
    header, rows, numeric = _cells(frame, lambda text: text.replace("|", "\\|"))
    width = [max(len(h), 3, *(len(r[j]) for r in rows)) for j, h in enumerate(header)]

    def line(cells):
        return (
            "| "
            + " | ".join(
                c.rjust(w) if num else c.ljust(w) for c, w, num in zip(cells, width, numeric)
            )
            + " |"
        )

    rule = (
        "|"
        + "|".join(
            ("-" * (w + 1) + ":") if num else (":" + "-" * (w + 1))
            for w, num in zip(width, numeric)
        )
        + "|"
    )
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "–": "--",
}


def latex_escape(text: str) -> str:
    return "".join(LATEX_SPECIAL.get(c, c) for c in text)


def latex(frame: pd.DataFrame, caption: str = "") -> str:
    """A booktabs ``tabular`` (needs ``\\usepackage{booktabs}``)."""
    header, rows, numeric = _cells(frame)
    lines = [
        f"% {latex_escape(caption)}" if caption else "% planecal table",
        r"\begin{tabular}{" + "".join("r" if n else "l" for n in numeric) + "}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in header) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(latex_escape(c) for c in row) + r" \\" for row in rows]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


# -- grouping -----------------------------------------------------------------------------------


def ordered(frame: pd.DataFrame, config: Config) -> pd.DataFrame:
    """Rows in the config's order: settings as planned, back-ends as listed, then seed."""
    setting_order = {s.setting_id: i for i, s in enumerate(config.settings)}
    solver_order = {s.label: i for i, s in enumerate(config.solvers)}
    key = pd.DataFrame(
        {
            "setting": frame["setting_id"].map(setting_order),
            "solver": frame["solver"].map(solver_order),
            "seed": frame["seed"],
        }
    )
    return frame.iloc[np.lexsort((key["seed"], key["solver"], key["setting"]))]


def varying(frame: pd.DataFrame, exclude=()) -> list[str]:
    """The setting columns whose value differs between rows, less those the variant (when it
    varies) already determines."""
    columns = [
        c for c in SETTING_COLUMNS if c not in exclude and frame[c].nunique(dropna=False) > 1
    ]
    if "variant" not in columns:
        return columns
    by_variant = frame.groupby("variant", sort=False)
    return [c for c in columns if c == "variant" or (by_variant[c].nunique(dropna=False) > 1).any()]


def _groups(frame: pd.DataFrame, keys: list[str]):
    return frame.groupby(keys, sort=False, dropna=False) if keys else [((), frame)]


def _key_dict(keys, values) -> dict:
    values = values if isinstance(values, tuple) else (values,)
    return dict(zip(keys, values))


def efficiency(ok: pd.DataFrame) -> float:
    """Mean Cramér–Rao trace over mean squared identifiable parameter error (1 = attains the
    bound); NaN where the setting is noise-free (see NOISE_FREE) or nothing converged."""
    scored = ok[ok["param_error_rel"] > 0]
    if not len(scored):
        return float("nan")
    induced = float(np.mean((scored["param_error"] / scored["param_error_rel"]) ** 2))
    crb, mse = float(ok["crb_trace"].mean()), float(np.mean(ok["param_error"] ** 2))
    return crb / mse if crb >= NOISE_FREE * induced else float("nan")


def efficiency_interval(ok: pd.DataFrame, level_z: float = 1.96) -> tuple[float, float]:
    """The Monte-Carlo efficiency's 95 % confidence interval, by the delta method for the ratio of
    means c/e of the Cramér–Rao traces c_i and squared errors e_i over the n seeds: standard error
    std(c_i - eff e_i) / (sqrt(n) mean(e))."""
    eff = efficiency(ok)
    if not np.isfinite(eff) or len(ok) < 2:
        return float("nan"), float("nan")
    e = ok["param_error"].to_numpy() ** 2
    se = float(np.std(ok["crb_trace"].to_numpy() - eff * e, ddof=1) / (np.sqrt(len(e)) * e.mean()))
    return eff - level_z * se, eff + level_z * se


def analytic_efficiency(ok: pd.DataFrame) -> float:
    """Mean Cramér–Rao trace over the estimator's mean predicted squared error (its covariance
    from the noise model, :func:`.metrics.predicted_trace`); NaN where not predicted."""
    predicted = ok["predicted_trace"].dropna()
    return (
        float(ok["crb_trace"].mean() / predicted.mean())
        if len(predicted) == len(ok) and len(ok)
        else float("nan")
    )


def _median(ok: pd.DataFrame, column: str) -> float:
    values = ok[column].dropna()
    return float(values.median()) if len(values) else float("nan")


def _status_summary(group: pd.DataFrame) -> dict:
    tried = group[group["status"] != SKIPPED]
    converged = int((tried["status"] == CONVERGED).sum())
    failures = tried.loc[tried["status"] != CONVERGED, "status"].value_counts()
    summary = {
        "rows": len(group),
        "converged": f"{converged}/{len(tried)}" if len(tried) else "skipped",
    }
    summary["failures"] = ", ".join(f"{k} x{v}" for k, v in failures.items())
    if not len(tried):
        summary["failures"] = group["message"].iloc[0]
    return summary


# -- the tables ---------------------------------------------------------------------------------

EFFICIENCY_NOTE = (
    "Efficiency: mean Cramér–Rao trace / mean squared parameter error; – where the setting is "
    f"noise-free (Cramér–Rao trace below {NOISE_FREE:g} of the squared induced error: what error "
    "is left is model error, with no noise to be efficient against)."
)


def accuracy_table(frame: pd.DataFrame, config: Config) -> Table:
    unit = config.settings[0].robot.length_unit
    keys = varying(frame) + ["solver"]
    rows = []
    for values, group in _groups(frame, keys):
        ok = group[group["status"] == CONVERGED]
        rows.append(
            {
                **_key_dict(keys, values),
                **_status_summary(group),
                "param error (rel)": _median(ok, "param_error_rel"),
                f"param error lengths ({unit})": _median(ok, "param_error_lengths"),
                "param error angles (mrad)": _median(ok, "param_error_angles"),
                f"position RMS ({unit})": _median(ok, "position_rms"),
                f"raw RMS less translation ({unit})": _median(
                    ok, "position_rms_translation_removed"
                ),
                f"held-out plane RMS ({unit})": _median(ok, "heldout_rms_after"),
                f"calibration plane RMS ({unit})": _median(ok, "cal_rms_after"),
                "scale error (abs)": float(ok["scale_error"].abs().median())
                if len(ok)
                else float("nan"),
                "efficiency": efficiency(ok),
                "solve (s)": _median(ok, "solve_time"),
                "iterations": _median(ok, "iterations"),
            }
        )
    note = (
        "Medians over converged seeds. param error: identifiable parameter combinations, relative "
        "to the induced error there, and the norms of their length and angle parts; position RMS: "
        "over held-out configurations, after one joint alignment fitted on other configurations "
        "over exactly what plane data cannot fix (a translation, the unidentifiable parameter "
        "directions, and the length scale where no gauge fixes it); raw RMS less translation: the "
        "estimate's raw error less its mean translation. " + EFFICIENCY_NOTE
    )
    return Table("accuracy", "Accuracy per back-end", pd.DataFrame(rows), note)


def noise_table(frame: pd.DataFrame, config: Config) -> Table:
    unit = config.settings[0].robot.length_unit
    axis = config.report.noise_axis
    keys = [axis] + varying(frame, exclude=(axis,)) + ["solver"]
    rows = []
    for values, group in _groups(frame, keys):
        tried = group[group["status"] != SKIPPED]
        ok = tried[tried["status"] == CONVERGED]
        q25, q75 = (
            ok["position_rms"].quantile([0.25, 0.75]).tolist() if len(ok) else (np.nan, np.nan)
        )
        rows.append(
            {
                **_key_dict(keys, values),
                "rows": len(group),
                "failure rate": float(1 - len(ok) / len(tried)) if len(tried) else float("nan"),
                f"position RMS median ({unit})": _median(ok, "position_rms"),
                f"position RMS IQR ({unit})": q75 - q25,
                "param error (rel) median": _median(ok, "param_error_rel"),
                "efficiency": efficiency(ok),
            }
        )
    note = (
        "Failure rate: rows neither converged nor skipped. IQR: 75th minus 25th percentile over "
        "converged seeds. " + EFFICIENCY_NOTE
    )
    return Table("noise", f"Noise robustness against {axis}", pd.DataFrame(rows), note)


def runtime_table(frame: pd.DataFrame, config: Config) -> Table:
    keys = varying(frame) + ["solver"]
    rows = []
    for values, group in _groups(frame, keys):
        ok = group[group["status"] == CONVERGED]
        rows.append(
            {
                **_key_dict(keys, values),
                "touches": int(group["n_touches"].max())
                if group["n_touches"].notna().any()
                else float("nan"),
                "converged": _status_summary(group)["converged"],
                "problem build (s)": _median(group, "build_time"),
                "setup (s)": _median(ok, "setup_time"),
                "solve (s)": _median(ok, "solve_time"),
                "iterations": _median(ok, "iterations"),
            }
        )
    note = (
        "Medians over converged seeds; problem build (shared by the back-ends of a trial) over all "
        "rows."
    )
    return Table("runtime", "Runtime", pd.DataFrame(rows), note)


def parameters_table(frame: pd.DataFrame, config: Config) -> Table:
    """Induced versus identified error per parameter (the paper's Table 2 analogue), for the
    report's figure solver on the first seed of each variant's first setting."""
    solver = config.report.figure_solver
    robot = config.settings[0].robot
    names = robot.parameter_names
    units = [
        robot.length_unit if length else COMPLIANCE_UNIT if compliance else "rad"
        for length, compliance in zip(robot.is_length, robot.is_compliance)
    ]
    table = pd.DataFrame({"parameter": names, "unit": units})
    notes = []
    picks = _first_rows(frame, config, solver)
    shared_truth = len({row["induced"] for _, row in picks}) == 1
    if picks and shared_truth:
        table["induced"] = [json.loads(picks[0][1]["induced"])[n] for n in names]
    for variant, row in picks:
        free = set(str(row["free_set"]).split())
        expected = json.loads(row["induced_free"])
        identified = json.loads(row["identified"]) if isinstance(row["identified"], str) else {}
        tag = variant if len(picks) > 1 else ""
        if not shared_truth:
            table[f"{tag} induced".strip()] = [json.loads(row["induced"])[n] for n in names]
        table[f"{tag} expected".strip()] = [expected[n] if n in free else np.nan for n in names]
        table[f"{tag} identified".strip()] = [
            identified.get(n, np.nan) if n in free else np.nan for n in names
        ]
        held = [n for n in names if n not in free]
        notes.append(
            f"{variant or 'this setting'} ({row['formulation']}, {row['status']}): held at nominal "
            f"(–): {', '.join(held) or 'none'}; unidentifiable: "
            f"{row['unidentifiable'] if isinstance(row['unidentifiable'], str) else 'none'}; "
            + _agreement(frame, row, robot)
        )
    if not picks:
        notes.append(
            f"no trial of the first seed has a simulated data set for {solver} (see the messages "
            "in runs.csv)"
        )
    seed = picks[0][1]["seed"] if picks else "–"
    note = (
        f"Back-end {solver} ({figure_solver_reason(solver)}), seed {seed}. 'expected' is the "
        "induced error moved along the unidentifiable directions until the held parameters are "
        "zero: what an exact identification with that free set recovers.\n"
        + "\n".join(f"- {n}" for n in notes)
    )
    return Table(
        "parameters", "Induced and identified parameter errors (Table 2 analogue)", table, note
    )


def figure_solver_reason(solver: str) -> str:
    """Why the figures and per-trial tables show ``solver``."""
    return (
        "the default back-end"
        if solver == DEFAULT_SOLVER
        else "the config's [report] figure_solver"
    )


def _agreement(frame: pd.DataFrame, row: pd.Series, robot) -> str:
    """How far the other converged back-ends' identified errors (same trial) are from ``row``'s:
    the largest difference over the lengths and over the angles."""
    others = frame[
        (frame["setting_id"] == row["setting_id"])
        & (frame["seed"] == row["seed"])
        & (frame["solver"] != row["solver"])
        & (frame["status"] == CONVERGED)
    ]
    if not len(others) or not isinstance(row["identified"], str):
        return "no other converged back-end to compare"
    names = np.array(robot.parameter_names)
    mine = np.array([json.loads(row["identified"])[n] for n in names])
    gaps = np.abs(
        np.array([[json.loads(v)[n] for n in names] for v in others["identified"]]) - mine
    ).max(axis=0)
    length, angle = gaps[robot.is_length].max(), gaps[~robot.is_length].max()
    return (
        f"the other converged back-ends ({', '.join(others['solver'])}) differ from these "
        f"identified errors by at most {format_number(length, 2)} {robot.length_unit} and "
        f"{format_number(angle, 2)} rad"
    )


def _first_rows(frame: pd.DataFrame, config: Config, solver: str) -> list[tuple[str, pd.Series]]:
    """(variant, row) of ``solver`` on the first seed of each variant's first setting, where that
    trial simulated its data set (a row whose simulation failed has no induced error to show)."""
    out = []
    for variant in dict.fromkeys(s.variant for s in config.settings):
        setting = next(s for s in config.settings if s.variant == variant)
        rows = frame[
            (frame["setting_id"] == setting.setting_id)
            & (frame["solver"] == solver)
            & (frame["seed"] == config.seeds[0])
            & frame["induced"].map(lambda value: isinstance(value, str))
        ]
        if len(rows):
            out.append(("" if variant == "default" else variant, rows.iloc[0]))
    return out


def table3_table(frame: pd.DataFrame, config: Config) -> Table:
    """The paper's Table 3 (mean over converged seeds of each statistic) for the report's figure
    solver, beside the paper's own numbers."""
    columns = [f"{stage} d{a}" for stage in TABLE3_STAGES for a in AXES]
    solver = config.report.figure_solver
    frame = frame[frame["solver"] == solver]
    keys = varying(frame) + ["solver"]
    rows = [
        {
            **{k: "" for k in keys},
            **({"solver": PAPER_LABEL}),
            "statistic": stat,
            **{
                f"{stage} d{a}": PAPER_TABLE3[stage][stat][j]
                for stage in TABLE3_STAGES
                for j, a in enumerate(AXES)
            },
        }
        for stat in TABLE3_STATS
    ]
    for values, group in _groups(frame, keys):
        ok = group[group["status"] == CONVERGED]
        for stat in TABLE3_STATS:
            rows.append(
                {
                    **_key_dict(keys, values),
                    "statistic": stat,
                    **{
                        f"{stage} d{a}": float(ok[f"{stage}_{stat}_d{a}"].mean())
                        if len(ok)
                        else np.nan
                        for stage in TABLE3_STAGES
                        for a in AXES
                    },
                }
            )
    table = pd.DataFrame(rows)[keys + ["statistic"] + columns]
    unit = config.settings[0].robot.length_unit
    note = (
        f"|dx|, |dy|, |dz| ({unit}) of the test touches on the planes perpendicular to x, y, z "
        "from the plane positions the calibrated model reports (the paper's reference), with the "
        f"nominal (before) and the calibrated (after) model; our rows ({solver}, "
        f"{figure_solver_reason(solver)}; the other back-ends' are in runs.csv) are means over "
        "converged seeds."
    )
    return Table("table3", "Accuracy on test touches (Table 3 analogue)", table, note)


def efficiency_table(frame: pd.DataFrame, config: Config) -> Table:
    """Per setting and back-end: the bound, the estimator's predicted and its Monte-Carlo mean
    squared identifiable parameter error, and the two efficiencies with the latter's interval."""
    keys = varying(frame) + ["solver"]
    rows = []
    for values, group in _groups(frame, keys):
        ok = group[group["status"] == CONVERGED]
        low, high = efficiency_interval(ok)
        rows.append(
            {
                **_key_dict(keys, values),
                "seeds": len(ok),
                "Cramér–Rao trace": float(ok["crb_trace"].mean()) if len(ok) else float("nan"),
                "predicted MSE": float(ok["predicted_trace"].mean()) if len(ok) else float("nan"),
                "Monte-Carlo MSE": float(np.mean(ok["param_error"] ** 2))
                if len(ok)
                else float("nan"),
                "efficiency (analytic)": analytic_efficiency(ok),
                "efficiency (Monte Carlo)": efficiency(ok),
                "95 % CI low": low,
                "95 % CI high": high,
            }
        )
    note = (
        "Mean squared error of the identifiable parameter combinations (scaled units: length "
        "units, angles times the reach) over converged seeds. Analytic: mean Cramér–Rao trace / "
        "mean predicted squared error of the estimator (its formulation linearised at the truth, "
        "under the simulated noise model: exact to first order whatever the noise's "
        "distribution); Monte Carlo: the same bound / the mean squared error found, with a 95 % "
        "confidence interval (delta method over seeds). " + EFFICIENCY_NOTE
    )
    return Table("efficiency", "Statistical efficiency per estimator", pd.DataFrame(rows), note)


BUILDERS = {
    "accuracy": accuracy_table,
    "efficiency": efficiency_table,
    "noise": noise_table,
    "runtime": runtime_table,
    "parameters": parameters_table,
    "table3": table3_table,
}


def build_tables(frame: pd.DataFrame, config: Config) -> list[Table]:
    frame = ordered(frame, config)
    return [BUILDERS[name](frame, config) for name in config.report.tables]


def write_tables(frame: pd.DataFrame, config: Config, out) -> list[str]:
    """Write each table as ``tables/NAME.{md,csv,tex}`` under ``out``; their report sections."""
    out = Path(out)
    sections = []
    for table in build_tables(frame, config) if len(frame) else []:
        body = markdown(table.frame)
        text = f"## {table.title}\n\n{body}\n\n{table.note}\n".rstrip() + "\n"
        write_atomically(out / "tables" / f"{table.name}.md", text)
        write_atomically(out / "tables" / f"{table.name}.csv", table.frame.to_csv(index=False))
        write_atomically(out / "tables" / f"{table.name}.tex", latex(table.frame, table.title))
        sections.append(text)
    return sections


def write_report(config: Config, out, sections: list[str], figures=()) -> None:
    """Write the tables' ``sections`` (:func:`write_tables`) and the figures into ``report.md``."""
    out = Path(out)
    figure_lines = [f"![{Path(p).stem}]({Path(p).relative_to(out).as_posix()})" for p in figures]
    heading = f"# {config.name}\n\n{config.description}\n".rstrip() + "\n"
    document = "\n".join(
        [
            heading,
            *sections,
            *(["## Figures\n\n" + "\n\n".join(figure_lines) + "\n"] if figure_lines else []),
        ]
    )
    write_atomically(out / "report.md", document)
