"""flexpath — learned feedforward control for robots with elastic joints.

Implements (and extends) the learning feedforward control of F. Lange and
G. Hirzinger for robots with elastic joints (ICRA 1999): identify coarse joint models,
optimise the commands of a training path in O(N), and learn a feedforward
controller (Eq. 4) that generalises to untrained paths and robots.
"""

__version__ = "0.1.0"
