"""``python -m flexpath …`` — the same as the ``flexpath`` command."""

import sys

from .cli.main import main

sys.exit(main())
