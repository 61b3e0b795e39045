"""``python -m mcm_ldm_core`` runs the ``mcm-ldm`` command line."""

import sys

from .commands.cli import main

sys.exit(main())
