"""``python -m slung.cli`` = the ``slung`` command."""

import sys

from slung.cli import main

sys.exit(main())
