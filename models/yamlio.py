"""YAML reading that remembers line numbers, so errors can name the line of a bad field."""

from __future__ import annotations

from pathlib import Path

import yaml

from .checks import expect_keys, expect_number
from .errors import InputError

LINE_KEY = "__line__"


class _LineLoader(yaml.SafeLoader):
    def construct_mapping(self, node, deep=False):
        mapping = super().construct_mapping(node, deep=deep)
        mapping[LINE_KEY] = node.start_mark.line + 1
        return mapping


def read_yaml(path) -> dict:
    """Parse a YAML file into dicts that carry their 1-based line under ``__line__``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", file=str(path)) from None
    if not text.strip():
        raise InputError("file is empty", file=str(path))
    try:
        data = yaml.load(text, Loader=_LineLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise InputError(f"not valid YAML ({getattr(exc, 'problem', exc)})", file=str(path),
                         line=None if mark is None else mark.line + 1) from None
    if not isinstance(data, dict):
        raise InputError("expected a mapping at the top level", file=str(path), line=1)
    return data


def line_of(node, default=None):
    return node.get(LINE_KEY, default) if isinstance(node, dict) else default


def check_keys(node: dict, allowed, *, file, field_prefix: str):
    """:func:`~.checks.expect_keys` on a parsed node, at its line, its line marker ignored."""
    expect_keys(node, allowed, prefix=field_prefix, file=file, line=line_of(node), ignore=(LINE_KEY,))


def number(node: dict, key: str, *, file, field: str, default=None) -> float:
    """``node[key]`` checked by :func:`~.checks.expect_number`; ``default`` where it is absent
    (without one, its absence is an InputError naming the field)."""
    if key not in node or node[key] is None:
        if default is None:
            raise InputError("missing required number", file=file, line=line_of(node), field=field)
        return default
    return expect_number(node[key], field=field, file=file, line=line_of(node))
