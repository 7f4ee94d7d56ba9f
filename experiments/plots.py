"""Figures (matplotlib, Agg, PNG) from ``runs.csv`` and the configs' settings.

* ``fig3``: the paper's Fig. 3: each calibration touch's deviation from its plane, before
  (dashed, nominal model) and after (solid, calibrated model) calibration, in plane blocks
  (X: the x component on the plane perpendicular to x, then Y, then Z); a lower panel shows the
  after-calibration curve on its own scale.
* ``fig4``: the paper's Fig. 4: differences between consecutive test touches on the same plane
  (the x component on the X plane, ...) as predicted before and after calibration.
* ``accuracy_vs_noise``: median held-out position error (band: interquartile range) against the
  noise axis, one line per back-end.
* ``runtime_vs_touches``: median solve time (and setup, dotted) against the number of touches,
  log-log.

The per-touch figures show the report's figure solver on the first seed of each variant's
first setting (one file per variant).  They re-simulate the trial (a pure function of setting
and seed) and rebuild the calibrated robot from the identified errors stored in the row, so
they need no solver.  The reference planes are those the calibrated model reports (as for
Table 3).
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.ticker  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from planecal.models.files import file_slug  # noqa: E402
from planecal.models.simulate import simulate  # noqa: E402

from . import metrics  # noqa: E402
from .runs import CONVERGED  # noqa: E402
from .schema import Config, Setting  # noqa: E402
from .tables import ordered, varying  # noqa: E402

# text.parse_math off: names from the user's files ("a$\\frac$b") are drawn as written, not as TeX
STYLE = {"text.parse_math": False, "figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9,
         "axes.titlesize": 10, "legend.fontsize": 8}


def write_figures(frame: pd.DataFrame, config: Config, out) -> list[Path]:
    """Draw the figures the config's ``[report]`` asks for into ``out/figures``; their paths."""
    folder = Path(out) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    frame = ordered(frame, config) if len(frame) else frame
    paths = []
    with plt.rc_context(STYLE):
        for name in config.report.figures:
            if name in ("fig3", "fig4"):
                for variant, setting, row in _figure_rows(frame, config):
                    path = folder / (f"{name}.png" if variant == "default" else f"{name}_{file_slug(variant)}.png")
                    if (fig3 if name == "fig3" else fig4)(setting, row, path):
                        paths.append(path)
            elif len(frame):
                path = folder / f"{name}.png"
                if {"accuracy_vs_noise": accuracy_vs_noise, "runtime_vs_touches": runtime_vs_touches}[name](
                        frame, config, path):
                    paths.append(path)
    return paths



def _figure_rows(frame, config: Config):
    """(variant, setting, row) of the figure solver, first seed, first setting of each variant."""
    for variant in dict.fromkeys(s.variant for s in config.settings):
        setting = next(s for s in config.settings if s.variant == variant)
        rows = frame[(frame["setting_id"] == setting.setting_id) & (frame["solver"] == config.report.figure_solver)
                     & (frame["seed"] == config.seeds[0])] if len(frame) else frame
        if len(rows) and isinstance(rows.iloc[0]["identified"], str):
            yield variant, setting, rows.iloc[0]


def _models(setting: Setting, row):
    """The re-simulated data set and the calibrated robot of ``row``."""
    ds = simulate(setting.simulation_spec(int(row["seed"])))
    identified = json.loads(row["identified"])
    errors = np.array([identified[n] for n in ds.nominal.parameter_names])
    return ds, ds.nominal.with_parameters(ds.nominal.parameters + errors)


def _title(setting: Setting, row, what: str) -> str:
    parts = [] if setting.variant == "default" else [f"variant: {setting.variant}"]
    if setting["formulation"] not in setting.variant:
        parts.append(f"formulation: {setting['formulation']}")
    parts += [f"back-end: {row['solver']}", f"seed {int(row['seed'])}"]
    status = "" if row["status"] == CONVERGED else f" [{row['status']}]"
    return f"{what}\n{' · '.join(parts)}{status}"


def _block_axes(ax, labels, axis_names, named=True):
    """Vertical separators and (if ``named``) block names for consecutive plane blocks."""
    edges = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    bounds = np.concatenate([[0], edges, [len(labels)]])
    for e in edges:
        ax.axvline(e + 0.5, color="0.6", lw=0.8)
    for lo, hi in zip(bounds[:-1], bounds[1:]) if named else ():
        ax.text((lo + hi) / 2 + 0.5, 1.0, f"{labels[lo]} plane ({axis_names[lo]})", transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=8, color="0.3")


def _axis_names(reference, labels, prefix: str) -> np.ndarray:
    names = {}
    for label, (normal, _) in reference.items():
        k = metrics.axis_of(normal)
        names[label] = f"{prefix}{metrics.AXES[k]}" if k is not None else f"{prefix}n"
    return np.array([names[label] for label in labels])


def _before_after(path, title, x, before, after, labels, axis_names, ylabel, xlabel, unit):
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, height_ratios=(3, 2))
    top.plot(x, before, "--", color="tab:red", lw=1.1, label="before calibration (nominal model)")
    top.plot(x, after, "-", color="tab:blue", lw=1.3, label="after calibration")
    top.set_ylabel(f"{ylabel} ({unit})")
    _block_axes(top, labels, axis_names)
    top.set_title(title, pad=16)
    bottom.plot(x, after, "-", color="tab:blue", lw=1.1, marker=".", ms=3)
    bottom.set_ylabel(f"after calibration ({unit})")
    bottom.set_xlabel(xlabel)
    _block_axes(bottom, labels, axis_names, named=False)
    for ax in (top, bottom):
        ax.set_xlim(0.5, len(x) + 0.5)
    fig.legend(*top.get_legend_handles_labels(), loc="lower center", ncol=2, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def fig3(setting: Setting, row, path) -> bool:
    ds, calibrated = _models(setting, row)
    reference = metrics.reference_planes(calibrated, ds.touches, ds.planes)
    before = metrics.axis_deviations(ds.nominal, ds.touches, reference)
    after = metrics.axis_deviations(calibrated, ds.touches, reference)
    labels = ds.touches.labels
    unit = ds.nominal.length_unit
    _before_after(path, _title(setting, row, "Deviation of each calibration touch from its plane (Fig. 3)"),
                  np.arange(1, len(labels) + 1), before, after, labels, _axis_names(reference, labels, "d"),
                  "deviation from the plane", "calibration touch", unit)
    return True


def fig4(setting: Setting, row, path) -> bool:
    ds, calibrated = _models(setting, row)
    test = ds.test_touches
    if len(test) < 2:
        return False
    reference = metrics.reference_planes(calibrated, ds.touches, ds.planes)
    keep = test.labels[1:] == test.labels[:-1]
    diffs = [np.diff(metrics.axis_deviations(robot, test, reference))[keep] for robot in (ds.nominal, calibrated)]
    labels = test.labels[1:][keep]
    _before_after(path, _title(setting, row, "Differences between consecutive test touches on a plane (Fig. 4)"),
                  np.arange(1, len(labels) + 1), diffs[0], diffs[1], labels, _axis_names(reference, labels, "Δ"),
                  "consecutive-touch difference", "test touch pair", ds.nominal.length_unit)
    return True


MARKERS = "osD^vxP*"
SETUP_WORTH_SHOWING = 1e-3  # s: setups faster than this (nothing to prepare) are not drawn


def _panels(frame: pd.DataFrame, config: Config, exclude):
    """A figure with one panel per combination of the varying setting columns not in
    ``exclude``; returns the figure, [(axes, title, rows)] and a (colour, marker) per back-end."""
    keys = varying(frame, exclude=exclude)
    groups = list(frame.groupby(keys, sort=False)) if keys else [((), frame)]
    ncols = min(3, len(groups))
    nrows = -(-len(groups) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols + 0.6, 3.6 * nrows + 0.9), squeeze=False,
                             sharex=True, sharey=True)
    for ax in axes.flat[len(groups):]:
        ax.set_visible(False)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {s.label: (palette[i % len(palette)], MARKERS[i % len(MARKERS)]) for i, s in enumerate(config.solvers)}
    panels = [(ax, ", ".join(map(str, v if isinstance(v, tuple) else (v,))), rows)
              for ax, (v, rows) in zip(axes.flat, groups)]
    return fig, panels, styles


def _finish(fig, title: str, path) -> None:
    """Shared legend below the panels, a title above, log-scale ticks that do not collide."""
    handles = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.label_outer()
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=min(len(handles), 6), frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    fig.savefig(path)
    plt.close(fig)


def accuracy_vs_noise(frame: pd.DataFrame, config: Config, path) -> bool:
    axis = config.report.noise_axis
    if axis is None or not (frame["status"] == CONVERGED).any():
        return False
    unit = config.settings[0].robot.length_unit
    levels = np.sort(frame[axis].unique())
    noise_unit = {"noise.encoder": "rad", "noise.probe_step": unit, "noise.probe_repeatability": unit}.get(axis, "")
    fig, panels, styles = _panels(frame, config, (axis,))
    for ax, title, group in panels:
        ok = group[group["status"] == CONVERGED]
        for solver, rows in ok.groupby("solver", sort=False):
            colour, marker = styles[solver]
            stats = rows.groupby(axis)["position_rms"].quantile([0.25, 0.5, 0.75]).unstack()
            ax.plot(stats.index, stats[0.5], marker=marker, ms=4, mfc="none", color=colour, label=solver)
            ax.fill_between(stats.index, stats[0.25], stats[0.75], color=colour, alpha=0.1)
        ax.set_xscale("symlog", linthresh=levels[levels > 0].min() if (levels > 0).any() else 1.0)
        ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel(axis + (f" ({noise_unit})" if noise_unit else ""))
        ax.set_ylabel(f"held-out position RMS ({unit})")
    _finish(fig, f"{config.name}: accuracy against noise (median over seeds, band: interquartile range)", path)
    return True


def runtime_vs_touches(frame: pd.DataFrame, config: Config, path) -> bool:
    ok = frame[frame["status"] == CONVERGED]
    if not len(ok) or ok["n_touches"].nunique() < 2:
        return False
    fig, panels, styles = _panels(ok, config, ("touches_per_plane", "test_touches_per_plane"))
    for ax, title, group in panels:
        for solver, rows in group.groupby("solver", sort=False):
            colour, marker = styles[solver]
            stats = rows.groupby("n_touches")[["solve_time", "setup_time"]].median()
            ax.plot(stats.index, stats["solve_time"], marker=marker, ms=4, mfc="none", color=colour, label=solver)
            if stats["setup_time"].max() > SETUP_WORTH_SHOWING:
                ax.plot(stats.index, stats["setup_time"], ":", color=colour, lw=1.2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("number of calibration touches")
        ax.set_ylabel("median time (s)")
    _finish(fig, f"{config.name}: runtime against problem size (solid: solve, dotted: setup where > 1 ms)", path)
    return True
