"""The per-touch figures of the paper, drawn by :mod:`.plots`: ``fig3`` (each calibration touch's
deviation from its plane) and ``fig4`` (differences between consecutive test touches on a plane),
before and after calibration, for one trial.  The figure solver's curve is drawn; the caption says
why that back-end, and which others draw the same after-calibration curve to plotting precision
(PLOT_PRECISION) and which differ.  Each axis is in the length unit that makes its tick labels
plain numbers."""

from __future__ import annotations

import json
import textwrap
from collections.abc import Callable
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from planecal.experiments import metrics  # noqa: E402
from planecal.experiments.runs import CONVERGED  # noqa: E402
from planecal.experiments.schema import Setting  # noqa: E402
from planecal.experiments.tables import figure_solver_reason  # noqa: E402
from planecal.models.formatting import format_length, format_significant, length_scale  # noqa: E402
from planecal.models.simulate import simulate  # noqa: E402


@dataclass(frozen=True)
class PerTouch:
    """What a per-touch figure draws:
    ``curve(ds, robot, reference)`` and the labels of its points."""

    title: str
    curve: Callable  # (data set, robot, reference planes) -> one value per point
    labels: Callable  # data set -> the plane label of each point
    prefix: str
    ylabel: str
    xlabel: str


def _calibration_deviations(ds, robot, reference):
    return metrics.axis_deviations(robot, ds.touches, reference)


def _consecutive_pairs(ds):
    test = ds.test_touches
    return test.labels[1:] == test.labels[:-1]


def _test_differences(ds, robot, reference):
    return np.diff(metrics.axis_deviations(robot, ds.test_touches, reference))[
        _consecutive_pairs(ds)
    ]


PER_TOUCH = {
    "fig3": PerTouch(
        "Deviation of each calibration touch from its plane (Fig. 3)",
        _calibration_deviations,
        lambda ds: ds.touches.labels,
        "d",
        "deviation from the plane",
        "calibration touch",
    ),
    "fig4": PerTouch(
        "Differences between consecutive test touches on a plane (Fig. 4)",
        _test_differences,
        lambda ds: ds.test_touches.labels[1:][_consecutive_pairs(ds)],
        "Δ",
        "consecutive-touch difference",
        "test touch pair",
    ),
}
# Back-ends agree to plotting precision where their after-calibration curves differ by less than
# this fraction of the curve's range (a fraction of a pixel at the saved size).
PLOT_PRECISION = 2e-3
MARGINS = {
    "left": 0.09,
    "right": 0.975,
    "bottom": 0.2,
    "top": 0.9,
    "hspace": 0.1,
}  # of the 8 x 6.6 in figure


def _calibrated(ds, row):
    identified = json.loads(row["identified"])
    errors = np.array([identified[n] for n in ds.nominal.parameter_names])
    return ds.nominal.with_parameters(ds.nominal.parameters + errors)


def per_touch_figure(
    kind: PerTouch, setting: Setting, rows: pd.DataFrame, path, datasets=None
) -> bool:
    """Fig. 3 or 4 of the first of ``rows`` (the figure solver); the caption names the others that
    agree with it to plotting precision.  ``datasets``: data sets simulated ahead, by (setting id,
    seed); the trial's is simulated again where it is not among them."""
    seed = int(rows.iloc[0]["seed"])
    ds = (datasets or {}).get((setting.setting_id, seed))
    ds = simulate(setting.simulation_spec(seed)) if ds is None else ds
    labels = kind.labels(ds)
    if len(labels) < 2:
        return False
    robots = {row["solver"]: _calibrated(ds, row) for _, row in rows.iterrows()}
    references = {s: metrics.reference_planes(r, ds.touches, ds.planes) for s, r in robots.items()}
    after = {s: kind.curve(ds, robots[s], references[s]) for s in robots}
    shown = rows.iloc[0]
    shown_reference = references[shown["solver"]]
    before = kind.curve(ds, ds.nominal, shown_reference)
    caption = _agreement(shown, after, rows, ds.nominal.length_unit)
    _before_after(
        path,
        _title(setting, kind.title),
        caption,
        np.arange(1, len(labels) + 1),
        before,
        after[shown["solver"]],
        labels,
        _axis_names(shown_reference, labels, kind.prefix),
        kind.ylabel,
        kind.xlabel,
        ds.nominal.length_unit,
    )
    return True


def _agreement(shown, after: dict, rows: pd.DataFrame, unit: str) -> str:
    """Which back-end is drawn and why, and which others coincide with it or differ."""
    name = shown["solver"]
    status = "" if shown["status"] == CONVERGED else f" (status: {shown['status']})"
    text = (
        f"Drawn: back-end {name} ({figure_solver_reason(name)}){status}, seed {int(shown['seed'])}."
    )
    curve = after[name]
    tolerance = PLOT_PRECISION * max(float(np.ptp(curve)), np.finfo(float).tiny)
    converged = set(rows.loc[rows["status"] == CONVERGED, "solver"])
    gaps = {
        s: float(np.max(np.abs(c - curve)))
        for s, c in after.items()
        if s != name and s in converged
    }
    same = [s for s, gap in gaps.items() if gap <= tolerance]
    apart = [
        f"{s} (by up to {format_length(gap, unit)})" for s, gap in gaps.items() if gap > tolerance
    ]
    if same:
        text += (
            f" {', '.join(same)} draw the same after-calibration curve to plotting precision "
            f"(within {format_significant(100 * PLOT_PRECISION, 1)} % of its range)."
        )
    if apart:
        text += f" Not drawn, as they differ: {', '.join(apart)}."
    return text


def _title(setting: Setting, what: str) -> str:
    parts = [] if setting.variant == "default" else [f"variant: {setting.variant}"]
    if setting["formulation"] not in setting.variant:
        parts.append(f"formulation: {setting['formulation']}")
    return f"{what}\n{' · '.join(parts)}" if parts else what


def _block_axes(ax, labels, axis_names, named=True):
    """Vertical separators and (if ``named``) block names for consecutive plane blocks."""
    edges = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    bounds = np.concatenate([[0], edges, [len(labels)]])
    for e in edges:
        ax.axvline(e + 0.5, color="0.6", lw=0.8)
    for lo, hi in zip(bounds[:-1], bounds[1:]) if named else ():
        ax.text(
            (lo + hi) / 2 + 0.5,
            1.0,
            f"{labels[lo]} plane ({axis_names[lo]})",
            transform=ax.get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontsize=8,
            color="0.3",
        )


def _axis_names(reference, labels, prefix: str) -> np.ndarray:
    names = {}
    for label, (normal, _) in reference.items():
        k = metrics.axis_of(normal)
        names[label] = f"{prefix}{metrics.AXES[k]}" if k is not None else f"{prefix}n"
    return np.array([names[label] for label in labels])


def _unit_for(values, unit: str) -> tuple[str, float]:
    """The length unit in which ``values`` (in ``unit``) make plain tick labels, and its factor."""
    return length_scale(float(np.max(np.abs(values))) if len(values) else 0.0, unit)


def _before_after(path, title, caption, x, before, after, labels, axis_names, ylabel, xlabel, unit):
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6.6), sharex=True, height_ratios=(3, 2))
    top_unit, factor = _unit_for(np.concatenate([before, after]), unit)
    top.plot(
        x,
        before * factor,
        "--",
        color="tab:red",
        lw=1.1,
        label="before calibration (nominal model)",
    )
    top.plot(x, after * factor, "-", color="tab:blue", lw=1.3, label="after calibration")
    top.set_ylabel(f"{ylabel} ({top_unit})")
    _block_axes(top, labels, axis_names)
    top.set_title(title, pad=16)
    after_unit, factor = _unit_for(after, unit)
    bottom.plot(x, after * factor, "-", color="tab:blue", lw=1.1, marker=".", ms=3)
    bottom.set_ylabel(f"after calibration ({after_unit})")
    bottom.set_xlabel(xlabel)
    _block_axes(bottom, labels, axis_names, named=False)
    for ax in (top, bottom):
        ax.set_xlim(0.5, len(x) + 0.5)
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
    fig.legend(
        *top.get_legend_handles_labels(),
        loc="lower center",
        ncol=2,
        frameon=False,
        bbox_to_anchor=(0.5, 0.075),
    )
    fig.text(
        0.02, 0.01, "\n".join(textwrap.wrap(caption, 130)), fontsize=7.5, color="0.25", va="bottom"
    )
    # fixed margins instead of tight_layout and its measuring draw: the tick labels are plain
    # numbers of a few digits (_unit_for), the title at most two lines
    fig.subplots_adjust(**MARGINS)
    fig.savefig(path)
    plt.close(fig)
