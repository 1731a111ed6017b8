"""``python -m flexpath …`` — the same as the ``flexpath`` command."""

import sys

from flexpath.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
