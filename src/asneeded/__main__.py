"""Run the command line as ``python -m asneeded``."""

import sys

from asneeded.apps.cli.main import main

sys.exit(main())
