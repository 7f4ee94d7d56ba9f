"""``python -m planecal.cli``: the ``planecal`` command line."""

import sys

from planecal.cli import entry

sys.exit(entry())
