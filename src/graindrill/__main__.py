"""``python -m graindrill``: the ``graindrill`` command line (:mod:`graindrill.cli`)."""

import sys

from graindrill.cli import main

sys.exit(main())
