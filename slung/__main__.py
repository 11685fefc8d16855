"""``python -m slung`` = the ``slung`` command."""

import sys

from slung.cli import main

sys.exit(main())
