"""Buckling, U-turn and J-shape theory: moved to :mod:`actintrack.theory`, re-exported here.

The library (:mod:`actintrack.plots`) and the simulator both use it, and the
simulator sits above the library (``simulation -> actintrack``), so the
theory lives in the library. ``from simulation import theory`` keeps working.
"""

from actintrack.theory import *  # noqa: F401,F403 - the public names, for code written before the move
from actintrack.theory import __all__  # noqa: F401
