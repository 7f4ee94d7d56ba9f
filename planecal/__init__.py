"""planecal: robot kinematic calibration from plane constraints (Zhong & Lewis, ICRA 1995)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("planecal")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
