"""The learned controller as data: Eq. 4's coefficients and models, its limits, its file and its versions.

* :mod:`.feedforward` — :class:`FeedforwardController` (apply, for a unit, save / load);
* :mod:`.fileformat` — the controller file: versions 1–6, what each holds, how an older reader refuses a newer one;
* :mod:`.fit` — :func:`fit_feedforward`, Level 3's fit to the optimal commands of Level 2;
* :mod:`.files` — :class:`PathCommands` (path mode's learned commands of one path) and
  :func:`load_controller`: either kind of file, by its format.
"""

from flexpath.controller.feedforward import FeedforwardController, check_commands
from flexpath.controller.files import PathCommands, controller_from_dict, for_unit, load_controller
from flexpath.controller.fit import fit_feedforward

__all__ = [
    "check_commands",
    "controller_from_dict",
    "FeedforwardController",
    "fit_feedforward",
    "for_unit",
    "load_controller",
    "PathCommands",
]
