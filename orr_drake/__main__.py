"""``python -m orr_drake`` runs the ``orr-nav`` command line."""

import sys

from orr_drake.cli import main

sys.exit(main())
