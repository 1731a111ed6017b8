"""Studies: the only place that composes the learner with the twin.

* :mod:`.demo` — :func:`~flexpath.studies.demo.run_demo`: the paper's experiment (Table 1, Figures 7–9) on the twin;
* :mod:`.twin` — :func:`train_twin`, :func:`refine_twin`: training and path mode with the twin as the plant;
* :mod:`.compare` — a learned controller against the standard one on any robot and path of the twin;
* :mod:`.geometry` — the error a unit's own geometry leaves under any controller of its type;
* :mod:`.ilc` — the textbook P-type ILC, the baseline of ``benchmarks``;
* :mod:`.fleet` — a controller trained on one robot, on a hundred others (Dask).
"""

from flexpath.studies.compare import Comparison, compare
from flexpath.studies.geometry import geometry_floor
from flexpath.studies.ilc import IlcResult, p_type_ilc
from flexpath.studies.twin import refine_twin, train_twin

__all__ = [
    "compare",
    "Comparison",
    "geometry_floor",
    "IlcResult",
    "p_type_ilc",
    "refine_twin",
    "train_twin",
]
