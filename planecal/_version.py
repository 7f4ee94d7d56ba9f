"""planecal's version, the one place it is written: the package build reads it
(``pyproject.toml``, ``[tool.setuptools.dynamic]``), and planecal reports it without loading
``importlib.metadata``."""

VERSION = "0.1.0"
