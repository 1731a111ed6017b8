"""The tests are laid out like ``src/flexpath``; the helpers they share live in ``tests/support``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))
