"""Text to values for the parameters that users type: frame ranges and points.

The command line and the campaign files (:mod:`pipelines.campaign_settings`)
both parse these; the library owns the parsing so that neither imports the
other. Errors name the Python parameter (``frames``, ``select_xy_um``); the
command line shows its own flags instead.
"""

from __future__ import annotations

import math

from .errors import ActintrackError

__all__ = ["parse_frames", "parse_xy"]


def parse_frames(text: str | None, parameter: str = "frames") -> slice:
    """``"A:B"`` as a slice (Python slice semantics; either side may be empty).

    Parameters
    ----------
    text : str or None
        ``"10:200"``, ``":50"``, ``"3:"``; None selects every frame.
    parameter : str
        The name the error message uses for the value.

    Raises
    ------
    ActintrackError
        Not of the form A:B with whole numbers.

    Examples
    --------
    >>> parse_frames("10:200")
    slice(10, 200, None)
    >>> parse_frames(":50"), parse_frames(None)
    (slice(None, 50, None), slice(None, None, None))
    """
    if text is None:
        return slice(None)
    parts = str(text).split(":")
    if len(parts) != 2:
        raise ActintrackError(f"{parameter} {text!r}: expected A:B, for example 10:200 or :50", parameter=parameter)
    try:
        start, stop = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise ActintrackError(f"{parameter} {text!r}: A and B must be whole numbers", parameter=parameter) from None
    return slice(start, stop)


def parse_xy(value, parameter: str = "select_xy_um") -> tuple[float, float] | None:
    """A point ``"X,Y"`` (or ``"X;Y"``, or two numbers) as two finite floats; None stays None.

    Examples
    --------
    >>> parse_xy("12.5,8")
    (12.5, 8.0)
    >>> parse_xy([1, 2])
    (1.0, 2.0)
    """
    if value is None:
        return None
    if isinstance(value, str):
        value = value.replace(";", ",").split(",")
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{parameter} {value!r}: expected two numbers X,Y, for example 12.5,8",
                              parameter=parameter) from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ActintrackError(f"{parameter} {value!r}: expected two finite numbers", parameter=parameter)
    return (x, y)
