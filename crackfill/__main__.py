"""``python -m crackfill`` runs the command line."""

import sys

from crackfill.cli import main

sys.exit(main())
