"""Errors raised by the simulator.

A bad parameter is a bad input (:class:`actintrack.errors.ActintrackError`,
exit code 2); a blow-up of the time stepper is a numerical failure
(:class:`actintrack.errors.NumericalError`, exit code 3).
"""

from __future__ import annotations

from actintrack.errors import ActintrackError, NumericalError

__all__ = ["SimulationParameterError", "SimulationBlowUpError"]


class SimulationParameterError(ActintrackError):
    """A simulation parameter is out of range or inconsistent."""


class SimulationBlowUpError(NumericalError):
    """The time stepper failed (non-finite state, lost positive definiteness, runaway step).

    Raised instead of writing a trajectory that cannot be trusted; the message
    says when it happened and what to change (usually a smaller ``dt``).
    """
