"""``python -m fresnelfit.cli``: the ``fresnelfit`` command."""

import sys

from . import console

sys.exit(console())
