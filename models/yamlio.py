"""YAML reading that remembers line numbers, so errors can name the line of a bad field, and
that refuses what a hand-written file never needs: duplicate keys, nesting deeper than
:data:`MAX_DEPTH` and aliases that expand past :data:`MAX_NODES` nodes (an alias bomb)."""

from __future__ import annotations

import re

import yaml
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError

from .checks import expect_keys, expect_number
from .errors import InputError
from .files import read_text

LINE_KEY = "__line__"
MAX_DEPTH = 64
MAX_NODES = 100_000  # nodes of the document with every alias expanded
MERGE_TAG = "tag:yaml.org,2002:merge"


class _LineLoader(yaml.SafeLoader):
    """SafeLoader that records each mapping's line and bounds depth, alias expansion and keys."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth, self._expanded, self._weight = 0, 0, {}

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            node = self.anchors.get(event.anchor)
            if node is not None and id(node) not in self._weight:
                raise ComposerError(
                    None, None, f"alias *{event.anchor} refers to itself", event.start_mark
                )
            self._count(self._weight.get(id(node), 0), event.start_mark)
            return super().compose_node(parent, index)
        mark = self.peek_event().start_mark
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise ComposerError(None, None, f"nested more than {MAX_DEPTH} levels deep", mark)
        before = self._expanded
        self._count(1, mark)
        node = super().compose_node(parent, index)
        self._depth -= 1
        self._weight[id(node)] = self._expanded - before
        return node

    def _count(self, nodes: int, mark) -> None:
        self._expanded += nodes
        if self._expanded > MAX_NODES:
            raise ComposerError(
                None, None, f"aliases expand the document past {MAX_NODES} nodes", mark
            )

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == MERGE_TAG:
                continue
            key = self.construct_object(key_node)
            try:
                duplicate = key in seen
            except TypeError:  # unhashable: the base class says so
                continue
            if duplicate:
                raise ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        mapping = super().construct_mapping(node, deep=deep)
        mapping[LINE_KEY] = node.start_mark.line + 1
        return mapping


# YAML 1.1 reads 1e-3 (no dot) as text; every hand-written
# number file means a float, as YAML 1.2 does
_LineLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9]+(?:\.[0-9]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def read_yaml(path) -> dict:
    """Parse a YAML file into dicts that carry their 1-based line under ``__line__``."""
    text = read_text(path)
    path = str(path)
    if not text.strip():
        raise InputError("file is empty", file=path)
    try:
        data = yaml.load(text, Loader=_LineLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or exc
        raise InputError(
            f"not valid YAML ({problem})", file=path, line=None if mark is None else mark.line + 1
        ) from None
    except ValueError as exc:  # an integer past Python's int-to-text limit
        raise InputError(f"not valid YAML ({exc})", file=path) from None
    if not isinstance(data, dict):
        raise InputError("expected a mapping at the top level", file=str(path), line=1)
    return data


def line_of(node, default=None):
    return node.get(LINE_KEY, default) if isinstance(node, dict) else default


def check_keys(node: dict, allowed, *, file, field_prefix: str):
    """:func:`~.checks.expect_keys` on a parsed node, at its line, its line marker ignored."""
    expect_keys(
        node, allowed, prefix=field_prefix, file=file, line=line_of(node), ignore=(LINE_KEY,)
    )


def number(node: dict, key: str, *, file, field: str, default=None) -> float:
    """``node[key]`` checked by :func:`~.checks.expect_number`; ``default`` where it is absent
    (without one, its absence is an InputError naming the field)."""
    if key not in node or node[key] is None:
        if default is None:
            raise InputError("missing required number", file=file, line=line_of(node), field=field)
        return default
    return expect_number(node[key], field=field, file=file, line=line_of(node))
