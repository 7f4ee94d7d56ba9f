"""YAML reading that remembers line numbers, so errors can name the line of a bad field."""

from __future__ import annotations

from pathlib import Path

import yaml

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
    """Raise on keys outside ``allowed`` (typos must not be silently ignored)."""
    for key in node:
        if key != LINE_KEY and key not in allowed:
            raise InputError(f"unknown key (allowed: {', '.join(sorted(allowed))})", file=file,
                             line=line_of(node), field=f"{field_prefix}{key}")


def number(node: dict, key: str, *, file, field: str, default=None) -> float:
    """A finite float from ``node[key]`` or an :class:`InputError` naming the field."""
    import math

    if key not in node or node[key] is None:
        if default is None:
            raise InputError("missing required number", file=file, line=line_of(node), field=field)
        return default
    value = node[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"expected a finite number, got {value!r}", file=file, line=line_of(node),
                         field=field)
    return float(value)
