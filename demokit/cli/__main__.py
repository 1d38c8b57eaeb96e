"""``python -m demokit.cli`` runs the command line, as ``python -m demokit`` does."""

import sys

from demokit.cli import main

sys.exit(main())
