"""Brownian slender-body simulator of an inextensible filament in a linear flow (2D).

The model of Liu et al. (PNAS 2018, supporting information): an inextensible
Euler-Bernoulli filament, local slender-body drag with slenderness
``c = -ln(eps^2 e)`` plus the non-local operator ``K`` (Tornberg and Shelley
2004), free ends, thermal noise obeying fluctuation-dissipation; dimensionless
with lengths in L and time in ``8 pi mu L^4 / B``.

>>> from simulation import SimulationParams, simulate
>>> traj = simulate(SimulationParams(mubar=5e4, lp_over_l=2.0, c=15, n_points=32, duration=10))
>>> traj.frames_table().columns[:3].tolist()
['frame', 'time_s', 'strain']

Modules: :mod:`~simulation.params` (parameters, automatic step),
:mod:`~simulation.model` (discrete operators), :mod:`~simulation.kernels`
(compiled loops), :mod:`~simulation.stepper` (time stepping, Brownian
forces), :mod:`~simulation.equilibrium` (exact thermal expectations),
:mod:`~simulation.linearised` (relaxation rates and buckling thresholds of the
discrete model), :mod:`~simulation.trajectory` (output tables).
"""

from __future__ import annotations

from .errors import SimulationBlowUpError, SimulationParameterError
from .params import FLOW_PRESETS, SimulationParams, slenderness_from_aspect_ratio
from .run import simulate
from .trajectory import Trajectory

__all__ = [
    "simulate",
    "SimulationParams",
    "Trajectory",
    "SimulationBlowUpError",
    "SimulationParameterError",
    "FLOW_PRESETS",
    "slenderness_from_aspect_ratio",
]
