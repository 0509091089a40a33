"""``python -m fresnelfit.cli``: the ``fresnelfit`` command."""

import sys

from . import main

sys.exit(main())
