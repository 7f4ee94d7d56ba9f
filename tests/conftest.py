"""Shared fixtures: simulated paper setups (seeded), built once per test session; the trf
back-end of tests/plugins installed as a separate package would be."""

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from planecal.models.simulate import paper_spec, simulate
from planecal.solvers import REGISTRY

TRF_PACKAGE = Path(__file__).parent / "plugins" / "planecal_trf"


@pytest.fixture(scope="session")
def paper_data():
    """The paper's Sect. 5 simulation: PUMA 560, three base-aligned planes x 40 touches."""
    return simulate(paper_spec(seed=0))


@pytest.fixture(scope="session")
def paper_data_gauge():
    """The same with a gauge plane Z2 200 mm above Z."""
    return simulate(paper_spec(gauge=True, seed=0))


@pytest.fixture(scope="session")
def plugin_site(tmp_path_factory) -> Path:
    """tests/plugins/planecal_trf installed by pip into a folder of its own (offline, no build
    isolation, from a copy so the build leaves nothing in the source tree): a folder that, on
    ``sys.path`` or PYTHONPATH, makes its ``trf`` entry point discoverable."""
    tmp = tmp_path_factory.mktemp("plugin")
    source = shutil.copytree(
        TRF_PACKAGE,
        tmp / "source",
        ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"),
    )
    site = tmp / "site"
    offline = "--quiet --no-deps --no-build-isolation --no-index --disable-pip-version-check"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", *offline.split(), "--target", site, source],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, f"pip could not install {TRF_PACKAGE}:\n{done.stderr}"
    return site


@pytest.fixture
def on_path():
    """Put folders on ``sys.path`` for one test, the solver registry discovering plug-ins again
    with them and without them after; the modules imported from them are forgotten."""
    added = []

    def add(folder: Path) -> None:
        sys.path.insert(0, str(folder))
        added.append(str(folder))
        importlib.invalidate_caches()
        REGISTRY.refresh()

    yield add
    for folder in added:
        sys.path.remove(folder)
        for name, module in list(sys.modules.items()):
            if str(getattr(module, "__file__", None) or "").startswith(folder):
                del sys.modules[name]
    REGISTRY.refresh()


@pytest.fixture
def trf_plugin(plugin_site, on_path) -> str:
    """The ``trf`` plug-in discoverable for one test; its name."""
    on_path(plugin_site)
    return "trf"
