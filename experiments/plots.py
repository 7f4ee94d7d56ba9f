"""Figures (matplotlib, Agg, PNG) from ``runs.csv`` and the configs' settings.

``fig3`` and ``fig4`` are the paper's (each touch's deviation from its plane, and differences of
consecutive test touches, before and after calibration; :mod:`.touch_plots`, drawn for the first
seed of each variant's first setting from the report's figure solver, with a caption saying which
other back-ends agree); ``accuracy_vs_noise`` the held-out position and parameter errors against
the noise axis beside the Cramér–Rao bound; ``accuracy_by_setting`` one panel per variant (the
design study's); ``runtime_vs_touches`` solve and setup time against touches, log-log, with each
back-end's fitted growth exponent.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from planecal.experiments.runs import CONVERGED  # noqa: E402
from planecal.experiments.schema import Config  # noqa: E402
from planecal.experiments.tables import ordered, varying  # noqa: E402
from planecal.experiments.touch_plots import PER_TOUCH, per_touch_figure  # noqa: E402
from planecal.models.files import file_slug  # noqa: E402
from planecal.models.formatting import format_setting, format_significant  # noqa: E402
from planecal.models.simulate import simulate  # noqa: E402

# text.parse_math off: names from the user's files ("a$\\frac$b") are drawn as written, not as TeX
STYLE = {
    "text.parse_math": False,
    "figure.dpi": 110,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "font.size": 9,
    "axes.titlesize": 10,
    "legend.fontsize": 8,
}


def write_figures(frame: pd.DataFrame, config: Config, out, datasets=None) -> list[Path]:
    """Draw the figures the config's ``[report]`` asks for into ``out/figures``; their paths.
    ``datasets``: the per-touch figures' data sets simulated ahead (:func:`figure_datasets`)."""
    folder = Path(out) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    frame = ordered(frame, config) if len(frame) else frame
    paths = []
    with plt.rc_context(STYLE):
        for name in config.report.figures:
            if name in PER_TOUCH:
                for variant, setting, rows in _figure_rows(frame, config):
                    path = folder / (
                        f"{name}.png"
                        if variant == "default"
                        else f"{name}_{file_slug(variant)}.png"
                    )
                    if per_touch_figure(PER_TOUCH[name], setting, rows, path, datasets):
                        paths.append(path)
            elif len(frame):
                path = folder / f"{name}.png"
                if {
                    "accuracy_vs_noise": accuracy_vs_noise,
                    "runtime_vs_touches": runtime_vs_touches,
                    "accuracy_by_setting": accuracy_by_setting,
                }[name](frame, config, path):
                    paths.append(path)
    return paths


def figure_datasets(config: Config) -> dict:
    """The data sets the per-touch figures draw (each variant's first setting, the first seed),
    simulated: {(setting_id, seed): data set}."""
    if not any(name in PER_TOUCH for name in config.report.figures):
        return {}
    firsts = {s.variant: s for s in reversed(config.settings)}.values()
    return {
        (s.setting_id, config.seeds[0]): simulate(s.simulation_spec(config.seeds[0]))
        for s in firsts
    }


def _figure_rows(frame, config: Config):
    """(variant, setting, rows) for the first seed of each variant's first setting: the rows with
    identified errors, the figure solver's first."""
    shown = config.report.figure_solver
    for variant in dict.fromkeys(s.variant for s in config.settings):
        setting = next(s for s in config.settings if s.variant == variant)
        rows = (
            frame[
                (frame["setting_id"] == setting.setting_id)
                & (frame["seed"] == config.seeds[0])
                & frame["identified"].map(lambda v: isinstance(v, str))
            ]
            if len(frame)
            else frame
        )
        if (rows["solver"] == shown).any():
            yield (
                variant,
                setting,
                pd.concat([rows[rows["solver"] == shown], rows[rows["solver"] != shown]]),
            )


MARKERS = "osD^vxP*"
SETUP_WORTH_SHOWING = 1e-3  # s: setups faster than this (nothing to prepare) are not drawn


def _panels(frame: pd.DataFrame, config: Config, exclude, rows: int = 1):
    """A figure with one panel (a column of ``rows`` axes) per combination of the varying setting
    columns not in ``exclude``, three to a line; returns the figure, [(axes, title, frame rows)]
    and a (colour, marker) per back-end.  The axes of one grid row share their y range."""
    keys = varying(frame, exclude=exclude)
    groups = list(frame.groupby(keys, sort=False)) if keys else [((), frame)]
    ncols = min(3, len(groups))
    nrows = -(-len(groups) // ncols)
    fig, axes = plt.subplots(
        nrows * rows,
        ncols,
        figsize=(4.2 * ncols + 0.6, 3.3 * nrows * rows + 1.1),
        squeeze=False,
        sharex=True,
        sharey="row",
    )
    columns = [
        tuple(axes[r * rows : (r + 1) * rows, c]) for r in range(nrows) for c in range(ncols)
    ]
    for unused in columns[len(groups) :]:
        for ax in unused:
            ax.set_visible(False)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {
        s.label: (palette[i % len(palette)], MARKERS[i % len(MARKERS)])
        for i, s in enumerate(config.solvers)
    }
    panels = [
        (
            column,
            ", ".join(
                v if k == "variant" else f"{k}={format_setting(v)}"
                for k, v in zip(keys, v if isinstance(v, tuple) else (v,))
            ),
            group,
        )
        for column, (v, group) in zip(columns, groups)
    ]
    return fig, panels, styles


SUPERSCRIPTS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def power_of_ten(value: float, _position=None) -> str:
    """A log axis's decade tick as plain text (10⁻⁵, 10⁰, 0; "" between decades): STYLE turns
    mathtext off, so matplotlib's own $10^{-5}$ labels would show as written."""
    if value == 0:
        return "0"
    exponent = round(math.log10(abs(value)))
    if not math.isclose(abs(value), 10.0**exponent, rel_tol=1e-9):
        return ""
    return ("−" if value < 0 else "") + "10" + str(exponent).translate(SUPERSCRIPTS)


def _finish(
    fig, title: str, path, note: str = "", shared_legend: bool = True, outer_labels: bool = True
) -> None:
    """A title above, (if ``shared_legend``) one legend below the
    panels, ``note`` at the foot, log-scale ticks that do not collide,
    (if ``outer_labels``) axis labels on the outer panels only."""
    handles = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
        for axis, scale in ((ax.xaxis, ax.get_xscale()), (ax.yaxis, ax.get_yscale())):
            if scale in ("log", "symlog"):
                axis.set_major_formatter(matplotlib.ticker.FuncFormatter(power_of_ten))
                axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        if outer_labels:
            ax.label_outer()
    lines = textwrap.wrap(note, int(fig.get_figwidth() * 16))
    foot = (0.1 + 0.13 * len(lines)) / fig.get_figheight()
    fig.text(0.01, 0.005, "\n".join(lines), fontsize=7.5, color="0.25", va="bottom")
    if shared_legend:
        fig.legend(
            handles.values(),
            handles.keys(),
            loc="lower center",
            ncol=min(len(handles), 7),
            frameon=False,
            bbox_to_anchor=(0.5, foot),
        )
    fig.suptitle(title)
    fig.tight_layout(rect=(0, foot + (0.5 / fig.get_figheight() if shared_legend else 0.0), 1, 1))
    fig.savefig(path)
    plt.close(fig)


def accuracy_vs_noise(frame: pd.DataFrame, config: Config, path) -> bool:
    """Per variant (columns): held-out position error (top) and RMS identifiable parameter error
    with the Cramér–Rao bound (bottom) against the noise axis."""
    axis = config.report.noise_axis
    if axis is None or not (frame["status"] == CONVERGED).any():
        return False
    unit = config.settings[0].robot.length_unit
    levels = np.sort(frame[axis].unique())
    noise_unit = {
        "noise.encoder": "rad",
        "noise.probe_step": unit,
        "noise.probe_repeatability": unit,
    }.get(axis, "")
    fig, panels, styles = _panels(frame, config, (axis,), rows=2)
    for (top, bottom), title, group in panels:
        ok = group[group["status"] == CONVERGED]
        for solver, rows in ok.groupby("solver", sort=False):
            colour, marker = styles[solver]
            stats = rows.groupby(axis)["position_rms"].quantile([0.25, 0.5, 0.75]).unstack()
            top.plot(
                stats.index, stats[0.5], marker=marker, ms=4, mfc="none", color=colour, label=solver
            )
            top.fill_between(stats.index, stats[0.25], stats[0.75], color=colour, alpha=0.1)
            rms = rows.groupby(axis)["param_error"].apply(lambda e: float(np.sqrt(np.mean(e**2))))
            bottom.plot(rms.index, rms, marker=marker, ms=4, mfc="none", color=colour)
        trials = group.drop_duplicates(["setting_id", "seed"])
        bound = np.sqrt(trials.groupby(axis)["crb_trace"].mean())
        bound = bound[np.isfinite(bound) & (bound > 0)]
        bottom.plot(
            bound.index,
            bound,
            "-",
            color="black",
            lw=1.6,
            alpha=0.8,
            label="Cramér–Rao bound",
            zorder=5,
        )
        top.set_title(title)
        top.set_ylabel(f"held-out position RMS ({unit})")
        bottom.set_ylabel(f"parameter error RMS ({unit}, scaled)")
        bottom.set_xlabel(axis + (f" ({noise_unit})" if noise_unit else ""))
        for ax in (top, bottom):
            ax.set_xscale(
                "symlog", linthresh=levels[levels > 0].min() if (levels > 0).any() else 1.0
            )
            ax.set_yscale("log")
    _finish(
        fig,
        f"{config.name}: accuracy against noise",
        path,
        "Top: median over seeds of the held-out position error (band: interquartile range). "
        "Bottom: RMS over seeds of the identifiable parameter error, in scaled units (lengths in "
        "the robot's unit, angles times the reach), and in black its Cramér–Rao bound "
        "(point-to-plane model of the simulated noise: false triggers are outside it, so no "
        "estimator need reach it there).",
    )
    return True


def accuracy_by_setting(frame: pd.DataFrame, config: Config, path) -> bool:
    """One panel per variant: each setting's median held-out position error (bars: interquartile
    range over converged seeds), one marker per back-end; "none converged" where none did."""
    if not (frame["status"] == CONVERGED).any():
        return False
    unit = config.settings[0].robot.length_unit
    variants = list(dict.fromkeys(frame["variant"]))
    ncols = min(3, len(variants))
    nrows = -(-len(variants) // ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(4.4 * ncols + 0.6, 3.6 * nrows + 1.4), squeeze=False, sharey=True
    )
    for ax in axes.flat[len(variants) :]:
        ax.set_visible(False)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    solvers = [s.label for s in config.solvers]
    for ax, variant in zip(axes.flat, variants):
        rows = frame[frame["variant"] == variant]
        keys = varying(rows)
        if {"planes", "n_planes"} <= set(keys):  # the count reads shorter than the list of labels
            keys.remove("planes")
        settings = list(dict.fromkeys(rows["setting_id"]))
        firsts = [rows[rows["setting_id"] == sid].iloc[0] for sid in settings]
        for j, solver in enumerate(solvers):
            ok = rows[(rows["solver"] == solver) & (rows["status"] == CONVERGED)]
            stats = ok.groupby("setting_id")["position_rms"].quantile([0.25, 0.5, 0.75]).unstack()
            stats = stats.reindex(settings)
            x = np.arange(len(settings)) + 0.12 * (j - (len(solvers) - 1) / 2)
            ax.errorbar(
                x,
                stats[0.5],
                yerr=[stats[0.5] - stats[0.25], stats[0.75] - stats[0.5]],
                fmt=MARKERS[j % len(MARKERS)],
                color=palette[j % len(palette)],
                ms=4,
                mfc="none",
                capsize=2,
                label=solver,
            )
        for i, sid in enumerate(settings):
            if not (rows.loc[rows["setting_id"] == sid, "status"] == CONVERGED).any():
                ax.text(
                    i,
                    0.03,
                    "none\nconverged",
                    transform=ax.get_xaxis_transform(),
                    ha="center",
                    fontsize=7,
                    color="tab:red",
                )
        labels = [", ".join(format_setting(r[k]) for k in keys) or variant for r in firsts]
        ax.set_xticks(
            np.arange(len(settings)),
            labels,
            rotation=30 if max(map(len, labels)) > 6 else 0,
            ha="right" if max(map(len, labels)) > 6 else "center",
            fontsize=7.5,
        )
        ax.set_xlim(-0.6, len(settings) - 0.4)
        ax.set_yscale("log")
        ax.set_title(variant)
        ax.set_xlabel(", ".join(keys))
        ax.set_ylabel(f"held-out position RMS ({unit})")
    _finish(
        fig,
        f"{config.name}: accuracy per setting",
        path,
        "Median over converged seeds of the held-out tip position error (after moving each "
        "estimate along the directions the data cannot identify); bars: interquartile range.",
        outer_labels=False,
    )
    return True


# The growth exponent of solve time is fitted over the sizes within this factor of the largest
# (the large-problem regime; at small sizes fixed per-call costs flatten the curve).
SLOPE_RANGE = 100.0


def growth_exponent(touches, seconds) -> tuple[float, tuple[float, float]]:
    """Least-squares slope of log(seconds) on log(touches) over the sizes within SLOPE_RANGE of
    the largest (NaN with fewer than two), and the range of sizes it is fitted over."""
    touches, seconds = np.asarray(touches, float), np.asarray(seconds, float)
    keep = (touches >= touches.max() / SLOPE_RANGE) & (seconds > 0)
    fitted = (
        (float(touches[keep].min()), float(touches[keep].max())) if keep.any() else (np.nan, np.nan)
    )
    if keep.sum() < 2:
        return float("nan"), fitted
    return float(np.polyfit(np.log(touches[keep]), np.log(seconds[keep]), 1)[0]), fitted


def runtime_vs_touches(frame: pd.DataFrame, config: Config, path) -> bool:
    ok = frame[frame["status"] == CONVERGED]
    if not len(ok) or ok["n_touches"].nunique() < 2:
        return False
    fig, panels, styles = _panels(ok, config, ("touches_per_plane", "test_touches_per_plane"))
    for (ax,), title, group in panels:
        for solver, rows in group.groupby("solver", sort=False):
            colour, marker = styles[solver]
            stats = rows.groupby("n_touches")[["solve_time", "setup_time"]].median()
            slope, fitted = growth_exponent(stats.index, stats["solve_time"])
            ax.plot(
                stats.index,
                stats["solve_time"],
                marker=marker,
                ms=4,
                mfc="none",
                color=colour,
                label=f"{solver}: slope {format_significant(slope, 2)}",
            )
            if stats["setup_time"].max() > SETUP_WORTH_SHOWING:
                ax.plot(stats.index, stats["setup_time"], ":", color=colour, lw=1.2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(title)
        ax.set_xlabel("number of calibration touches")
        ax.set_ylabel("median time (s)")
        ax.legend(
            loc="lower right",
            frameon=False,
            title_fontsize=7.5,
            title=f"slope of log solve time, fitted over {fitted[0]:,.0f}–{fitted[1]:,.0f} touches",
        )
    _finish(
        fig,
        f"{config.name}: runtime against problem size (solid: solve, dotted: setup where > 1 ms)",
        path,
        shared_legend=False,
    )
    return True
