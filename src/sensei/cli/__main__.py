"""``python -m sensei.cli ...``: the ``sensei`` command."""

import sys

from sensei.cli import main

sys.exit(main())
