"""flexpath — learned feedforward control for robots with elastic joints.

Implements (and extends) Lange & Hirzinger, "Learning of a controller for
non-recurring fast movements", ICRA 1999: identify coarse joint models,
optimise the commands of a training path in O(N), and learn a feedforward
controller (Eq. 4) that generalises to untrained paths and robots.
"""

__version__ = "0.1.0"
