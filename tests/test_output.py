"""What a researcher reads: the number formatter, the terminal summary of ``planecal run``,
configs found by name and listed, and configs written in planes.yaml's shapes."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from planecal import cli
from planecal.experiments import plots, summary, touch_plots
from planecal.experiments.config import find_config, load_config, shipped_configs
from planecal.experiments.progress import duration
from planecal.experiments.runs import RunsFile
from planecal.models.errors import InputError
from planecal.models.formatting import (
    format_column,
    format_length,
    format_milliseconds,
    format_significant,
)

RESULTS = Path(__file__).parents[1] / "results"


@pytest.mark.parametrize(
    "value, digits, text",
    [
        (0.000123456, 3, "0.000123"),
        (4.5, 3, "4.50"),
        (26012.0, 3, "26000"),
        (9.996, 3, "10.0"),
        (-0.0448, 2, "-0.045"),
        (0.0, 3, "0"),
        (float("nan"), 3, "–"),
    ],
)
def test_significant_figures_never_use_an_exponent(value, digits, text):
    assert format_significant(value, digits) == text


@pytest.mark.parametrize(
    "value, unit, text",
    [
        (12.34, "mm", "12.3 mm"),
        (0.9, "mm", "900 µm"),
        (0.0448, "mm", "44.8 µm"),
        (4.479e-05, "mm", "44.8 nm"),
        (0.02, "m", "20.0 mm"),
        (3.0, "in", "3.00 in"),
        (None, "mm", "–"),
    ],
)
def test_lengths_are_shown_in_the_unit_that_reads_as_a_plain_number(value, unit, text):
    assert format_length(value, unit) == text


def test_a_table_column_keeps_one_notation():
    assert format_column([8.27e-07, 0.4332, float("nan"), 0.0]) == [
        "8.270e-07",
        "4.332e-01",
        "–",
        "0",
    ]
    assert format_column([0.006949, 0.1193, 4]) == ["0.006949", "0.1193", "4"]
    assert format_column(["lm", 3]) == ["lm", "3"]


def test_durations():
    assert format_milliseconds(0.008628) == "8.63 ms" and format_milliseconds(26.0) == "26000 ms"
    assert [duration(s) for s in (4.4, 187, 3720)] == ["4 s", "3 min 07 s", "1 h 02 min"]


def test_the_quickstart_summary_fits_100_columns_one_line_per_variant_and_backend():
    """The Quickstart's config (by name) on its committed rows, as ``planecal run`` prints it."""
    config = load_config("paper_simulation")
    frame = RunsFile(RESULTS / "paper_simulation" / "runs.csv").frame()
    text = summary.summary_text(
        frame, config, "runs/paper_simulation", config.report.tables, ["f1", "f2"]
    )
    lines = text.splitlines()
    assert max(map(len, lines)) <= summary.WIDTH
    table = summary.summary_lines(frame, config)
    assert len(table) == 1 + len(config.settings) * len(config.solvers)
    assert table[0].split() == [
        "setting",
        "back-end",
        "converged",
        "position",
        "solve",
        "efficiency",
    ]
    first = table[1].split()  # aligned-difference, lm: every seed converges, the error in nm
    assert (
        first[:3] == ["aligned-difference", "lm", "10/10"] and first[4] == "nm" and first[6] == "ms"
    )
    assert "runs/paper_simulation/tables/accuracy.md (also .csv, .tex)" in text


def test_a_swept_variant_gets_a_heading_and_one_block_per_setting():
    config = load_config("noise_robustness")
    frame = RunsFile(RESULTS / "noise_robustness" / "runs.csv").frame()
    lines = summary.summary_lines(frame, config)
    assert max(map(len, lines)) <= summary.WIDTH
    variants = list(dict.fromkeys(s.variant for s in config.settings))
    assert len(lines) == 1 + len(variants) + len(config.settings) * len(config.solvers)
    assert lines[1] == variants[0] and lines[2].split()[:2] == ["noise.encoder=0", "lm"]
    assert lines[2 + len(config.solvers)].split()[0] == "noise.encoder=1e-05"


def test_configs_are_found_by_name_and_listed_with_their_question(capsys):
    assert set(shipped_configs()) == {
        "paper_simulation",
        "paper_experiment",
        "noise_robustness",
        "runtime_scaling",
        "design_study",
        "efficiency",
    }
    assert find_config("design_study") == shipped_configs()["design_study"]
    with pytest.raises(
        InputError, match=r"no_such: no such config file or shipped config \(shipped: design_study"
    ):
        find_config("no_such")
    assert cli.main(["configs"]) == 0
    out = capsys.readouterr().out
    for name, path in shipped_configs().items():
        question = load_config(path).question
        assert question and f"  {name}  " in out and question.split()[0] in out
    assert max(map(len, out.splitlines()[1:])) <= 100


ARRAY_SHAPE = """
[solvers.lm]
[[planes]]
label = "Z"
normal = [0, 0, 2]
offset = 0.0
[[planes]]
label = "Z2"
normal = [0, 0, 1]
offset = 200.0
offset_known = true
[[gauges]]
first = "Z"
second = "Z2"
distance = 200.0
"""
YAML_SHAPE = """
[solvers.lm]
[planes]
Z = {normal = [0, 0, 2], offset = 0.0}
Z2 = {normal = [0, 0, 1], offset = 200.0, offset_known = true}
[[gauges]]
planes = ["Z", "Z2"]
distance = 200.0
"""


def test_planes_and_gauges_in_planes_yaml_shape_define_the_same_setting(tmp_path):
    (tmp_path / "array.toml").write_text(ARRAY_SHAPE)
    (tmp_path / "yaml.toml").write_text(YAML_SHAPE)
    array, yaml = (load_config(tmp_path / f"{n}.toml").settings[0] for n in ("array", "yaml"))
    assert yaml.planes == array.planes and yaml.gauges == array.gauges
    assert yaml.setting_id == array.setting_id  # the same rows, resumable across the two spellings


@pytest.mark.parametrize(
    "text, field",
    [
        (YAML_SHAPE.replace("offset = 0.0}", 'offset = 0.0, label = "W"}'), "planes.Z.label"),
        (
            YAML_SHAPE.replace('planes = ["Z", "Z2"]', 'planes = ["Z", "Z2"]\nfirst = "Z"'),
            "gauges[0]",
        ),
        (YAML_SHAPE.replace('planes = ["Z", "Z2"]', 'planes = ["Z"]'), "gauges[0].planes"),
        (
            YAML_SHAPE.replace("Z2 = {normal = [0, 0, 1],", "Z2 = {normal = [0, 1],"),
            "planes.Z2.normal",
        ),
        ("planes = 3\n[solvers.lm]\n", "planes"),
    ],
)
def test_bad_planes_yaml_shapes_name_the_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=re.escape(f"bad.toml, field '{field}'")):
        load_config(path)


def test_growth_exponent_is_fitted_over_the_large_sizes():
    touches = np.array([10, 100, 1000, 10000, 100000])
    seconds = 1e-6 * touches**1.5 + 1e-4  # a fixed cost that flattens the small sizes
    slope, fitted = plots.growth_exponent(touches, seconds)
    assert fitted == (1000, 100000) and slope == pytest.approx(1.5, abs=0.05)
    assert np.isnan(
        plots.growth_exponent([10, 100000], [1.0, 2.0])[0]
    )  # one size in range: no slope


def test_the_caption_names_the_backends_that_agree_to_plotting_precision():
    curve = np.sin(np.arange(40.0)) * 1e-5  # mm
    rows = pd.DataFrame(
        {
            "solver": ["lm", "lstsq", "huber", "osqp"],
            "seed": 0,
            "status": ["converged", "converged", "converged", "failed"],
        }
    )
    after = {"lm": curve, "lstsq": curve + 1e-9, "huber": curve * 1.1, "osqp": curve * 3}
    caption = touch_plots._agreement(rows.iloc[0], after, rows, "mm")
    assert caption.startswith(
        "Drawn: back-end lm (the default back-end), seed 0. lstsq draw the same"
    )
    assert (
        "Not drawn, as they differ: huber (by up to 1.00 nm)." in caption and "osqp" not in caption
    )


def test_log_ticks_are_plain_text_powers_of_ten():
    assert [plots.power_of_ten(v) for v in (1e-5, 1.0, 1e3, 0.0, -1e-2, 3e-5)] == [
        "10⁻⁵",
        "10⁰",
        "10³",
        "0",
        "−10⁻²",
        "",
    ]


def test_per_touch_axes_are_in_the_unit_that_makes_plain_tick_labels():
    assert touch_plots._unit_for(np.array([2e-5, -4.2e-5]), "mm") == ("nm", 1e6)
    assert touch_plots._unit_for(np.array([12.0, -25.0]), "mm") == ("mm", 1.0)


SWEEP = """
name = "sweep"
touches_per_plane = 6
test_configurations = 10
seeds = 1
[noise]
probe_step = 1.0
[sweep]
noise.encoder = [0.0, 1e-4]
touches_per_plane = [6, 12]
[solvers.lm]
[report]
tables = ["noise", "runtime"]
figures = ["accuracy_vs_noise", "runtime_vs_touches"]
"""


def test_a_sweep_draws_accuracy_with_the_bound_and_runtime_with_slopes(tmp_path, capsys):
    (tmp_path / "sweep.toml").write_text(SWEEP.replace("touches_per_plane = 6\n", "", 1))
    assert (
        cli.main(
            ["run", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "out"), "--no-progress"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines() if str(tmp_path) not in line) <= summary.WIDTH
    assert "2 figure(s) in" in out
    for name in ("accuracy_vs_noise", "runtime_vs_touches"):
        assert (tmp_path / "out" / "figures" / f"{name}.png").read_bytes()[
            :8
        ] == b"\x89PNG\r\n\x1a\n"


FIG3 = """
name = "fig3"
robot = "puma560-paper"
touches_per_plane = 6
test_touches_per_plane = 3
length_error = 2.0
angle_error = 0.02
seeds = 1
[noise]
probe_step = 1e-6
[solvers.lm]
[solvers.lstsq]
[report]
tables = ["accuracy"]
figures = ["fig3"]
"""


def run_fig3(config: Path, out: Path) -> tuple[dict[str, bytes], str]:
    """``planecal run`` of the FIG3 config into ``out``: its figures' bytes by file name, and its
    report's figures section."""
    assert cli.main(["run", str(config), "--out", str(out), "--no-progress"]) == 0
    report = (out / "report.md").read_text()
    figures = {p.name: p.read_bytes() for p in (out / "figures").iterdir()}
    return figures, report[report.index("## Figures") :]


@pytest.fixture(scope="module")
def fig3_run(tmp_path_factory):
    """The FIG3 config run once, its figure drawn in the figure job's forked process: (the
    config's path, the output folder, what :func:`run_fig3` returned)."""
    folder = tmp_path_factory.mktemp("fig3")
    (folder / "fig3.toml").write_text(FIG3)
    return (
        folder / "fig3.toml",
        folder / "forked",
        run_fig3(folder / "fig3.toml", folder / "forked"),
    )


def test_figures_drawn_in_the_forked_process_are_those_drawn_here(tmp_path, monkeypatch, fig3_run):
    """The figure job draws in a forked process where it can; the files are the same as those
    drawn in the run's own process (no fork, or the forked process lost)."""
    from planecal.experiments import figure_job
    from planecal.experiments.config import load_config

    path, out, forked = fig3_run
    with monkeypatch.context() as patched:
        patched.setattr(figure_job.multiprocessing, "get_all_start_methods", lambda: ["spawn"])
        assert run_fig3(path, tmp_path / "here") == forked
    assert list(forked[0]) == ["fig3.png"] and "![fig3](figures/fig3.png)" in forked[1]
    config = load_config(path)
    with figure_job.FigureJob(config) as job:
        for process in job.pool._processes.values():
            process.kill()
            process.join()
        from planecal.experiments.runs import RunsFile

        job.draw(RunsFile(out / "runs.csv").frame(), tmp_path / "lost")
        assert [p.name for p in job.paths()] == ["fig3.png"]
    assert (tmp_path / "lost" / "figures" / "fig3.png").read_bytes() == forked[0]["fig3.png"]


def test_warnings_raised_drawing_in_the_forked_process_reach_the_run(
    tmp_path, monkeypatch, fig3_run
):
    """cli.main holds a command's warnings back and shows them once it succeeds: those raised in
    the figure job's process come back with the figures."""
    import warnings

    from planecal.experiments import figure_job, plots
    from planecal.experiments.config import load_config
    from planecal.experiments.runs import RunsFile

    path, out, _ = fig3_run
    frame = RunsFile(out / "runs.csv").frame()
    drawn = plots.write_figures

    def warning_figures(*args):
        warnings.warn("a warning while drawing", UserWarning, stacklevel=2)
        return drawn(*args)

    monkeypatch.setattr(
        plots, "write_figures", warning_figures
    )  # before the fork: the child has it
    config = load_config(path)
    with warnings.catch_warnings(record=True) as held, figure_job.FigureJob(config) as job:
        warnings.simplefilter("default")
        job.draw(frame, tmp_path / "again")
        assert [p.name for p in job.paths()] == ["fig3.png"]
    assert [str(w.message) for w in held] == ["a warning while drawing"]
