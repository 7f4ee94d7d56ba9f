"""``planecal configs``: the shipped experiment configs, each with the question it answers;
``planecal run NAME`` runs one (docs/configs.md describes the keys)."""

from __future__ import annotations

import textwrap

from planecal.experiments.config import CONFIG_DIR, load_config, shipped_configs

WIDTH = 100


def add_arguments(parser) -> None:
    """The command has no options."""


def main(args) -> int:
    configs = {name: load_config(path) for name, path in shipped_configs().items()}
    width = max(map(len, configs))
    print(f"Shipped experiment configs ({CONFIG_DIR}); run one with: planecal run NAME")
    for name, config in configs.items():
        text = config.question or config.description
        lines = textwrap.wrap(text, WIDTH - width - 4) or [""]
        print(f"  {name.ljust(width)}  {lines[0]}")
        for line in lines[1:]:
            print(" " * (width + 4) + line)
    return 0
