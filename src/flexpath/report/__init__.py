"""Figures and the HTML report: they draw and write what a study computed, and compute nothing.

* :mod:`.table1` — the paper's Table 1, the eight cases and the demo's rows (:class:`DemoResult`);
* :mod:`.figures` — matplotlib figures (analogs of Figures 3, 7–9, error
  along the path, error per learning iteration);
* :mod:`.html` — the self-contained report page.

The demo that fills them is :func:`flexpath.studies.demo.run_demo`.
"""

from flexpath.report.table1 import CASES, PAPER_TABLE1, DemoResult, DemoRow

__all__ = ["CASES", "PAPER_TABLE1", "DemoResult", "DemoRow"]
