"""Equilibrium statistics of a discrete worm-like chain: moved to :mod:`actintrack.equilibrium`.

:mod:`actintrack.resolution` samples equilibrium shapes, and the simulator
sits above the library (``simulation -> actintrack``), so the module lives in
the library and is re-exported here.
"""

from actintrack.equilibrium import *  # noqa: F401,F403 - the public names, for code written before the move
from actintrack.equilibrium import __all__  # noqa: F401
