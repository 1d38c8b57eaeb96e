"""``python -m demokit`` runs the command line."""

import sys

from demokit.cli import main

sys.exit(main())
