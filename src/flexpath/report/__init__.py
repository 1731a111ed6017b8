"""Figures and the HTML report of the paper's experiment on the digital twin.

* :mod:`.demo` — :func:`run_demo`: train, evaluate the eight cases of Table 1,
  write ``results.json``, the controllers, the figures and ``report.html``;
* :mod:`.table1` — the paper's Table 1 and the eight cases;
* :mod:`.figures` — matplotlib figures (analogs of Figures 3, 7–9, error
  along the path, error per learning iteration);
* :mod:`.html` — the self-contained report page.
"""

from .demo import DEMO_FILES, VARIANT_SEED, DemoProgress, DemoResult, DemoRow, demo_seeds, run_demo
from .table1 import CASES, PAPER_TABLE1

__all__ = [
    "CASES",
    "DEMO_FILES",
    "PAPER_TABLE1",
    "VARIANT_SEED",
    "DemoProgress",
    "DemoResult",
    "DemoRow",
    "demo_seeds",
    "run_demo",
]
