"""Local shear rate in the microfluidic channel, elasto-viscous number and slenderness.

The experiments of Liu et al. (PNAS 2018) use a vertical Hele-Shaw cell: a
rectangular duct of width ``W`` (along y, 150 um), height ``H`` (along z,
500 um), flow along x at a flow rate ``Q`` (5-7.5 nL/s), observed in the
plane ``z = 150 um`` above the bottom wall.  A filament feels the local
shear rate ``du/dy`` at its centre of mass; this module gives the duct flow
(:class:`ChannelGeometry`, :func:`duct_shear_rate`, :func:`y_from_velocity`),
the position of a filament from a stage record, and mubar, c and mubar/c with
their errors (:func:`elasto_viscous_number`, :func:`add_flow_columns`). Which
of these a run uses is its :class:`actintrack.flow.Flow`. The duct solution
and its accuracy: docs/flow.md.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd

from . import defaults
from .deprecation import deprecated_method
from .errors import ActintrackError

__all__ = [
    "DUCT_RTOL",
    "BOLTZMANN_J_K",
    "PN_UM2_PER_N_M2",
    "ChannelGeometry",
    "ElastoViscous",
    "pressure_gradient_over_viscosity",
    "duct_velocity",
    "duct_shear_rate",
    "duct_max_velocity",
    "y_from_velocity",
    "local_shear_rate",
    "read_stage_csv",
    "channel_y_from_stage",
    "lab_x_velocity",
    "y_from_com_velocity",
    "shear_rate_along_track",
    "bending_rigidity",
    "slenderness_c",
    "elasto_viscous_number",
    "add_flow_columns",
    "FLOW_COLUMNS",
]

#: Truncation error of the duct series relative to the flow's scale (see module docstring).
DUCT_RTOL = 1e-6
#: Boltzmann constant in J/K (exact, SI 2019).
BOLTZMANN_J_K = 1.380649e-23
#: 1 N m^2 = 1e12 pN x 1e12 um^2.
PN_UM2_PER_N_M2 = 1e24
#: 1 nL = 1e-12 m^3 = 1e6 um^3.
UM3_PER_NL = 1e6
_ZERO_CELSIUS_K = 273.15
_MAX_TERMS = 2_000_001  # odd index cap; reached only within ~1e-7 W of a top/bottom wall
_TERM_CHUNK = 4096

#: Columns that :func:`add_flow_columns` adds or fills.
FLOW_COLUMNS = ("shear_rate_s", "strain", "strain_err", "mubar", "mubar_err", "c", "c_err",
                "mubar_over_c", "mubar_over_c_err")


# --------------------------------------------------------------------------- geometry

def _positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ActintrackError(f"{name}: must be a positive finite number, got {value!r}")
    return value


@dataclasses.dataclass(frozen=True, kw_only=True)
class ChannelGeometry:
    """The rectangular channel and where it is observed.

    Parameters
    ----------
    width_um : float
        Width ``W`` of the channel along y (the shear-gradient direction), in um.
    height_um : float
        Height ``H`` of the channel along z (the optical axis), in um.
    z_um : float
        Height of the observation (focal) plane above the bottom wall, in um.
    flow_rate_nl_s : float
        Volumetric flow rate ``Q`` in nL/s (required: no default is assumed).

    The defaults are the paper's channel (W = 150 um, H = 500 um, z = 150 um).
    """

    width_um: float = defaults.WIDTH_UM
    height_um: float = defaults.HEIGHT_UM
    z_um: float = defaults.Z_UM
    flow_rate_nl_s: float

    def __post_init__(self):
        _positive("width_um", self.width_um)
        _positive("height_um", self.height_um)
        _positive("flow_rate_nl_s", self.flow_rate_nl_s)
        if not (0.0 <= float(self.z_um) <= float(self.height_um)):
            raise ActintrackError(
                f"z_um: the observation plane must lie inside the channel, 0..{self.height_um} um, got {self.z_um}")

    def velocity(self, y_um):
        """Flow velocity (um/s) at ``y_um`` in the observation plane."""
        return duct_velocity(y_um, self.z_um, self.width_um, self.height_um, self.flow_rate_nl_s)

    def shear_rate(self, y_um):
        """``du/dy`` (1/s) at ``y_um`` in the observation plane."""
        return duct_shear_rate(y_um, self.z_um, self.width_um, self.height_um, self.flow_rate_nl_s)

    def max_velocity(self) -> float:
        """Largest velocity in the observation plane (at the centre line), um/s."""
        return duct_max_velocity(self.z_um, self.width_um, self.height_um, self.flow_rate_nl_s)


# --------------------------------------------------------------------------- duct series

def _odd(n_max: int) -> np.ndarray:
    return np.arange(1, n_max + 1, 2, dtype=float)


def _flow_rate_factor(width_um: float, height_um: float) -> float:
    """``1 - 192 W/(pi^5 H) sum_odd tanh(n pi H/(2W))/n^5``, summed to 1e-14 relative."""
    # remainder after odd N is below sum_{n>N} n^-5 < 1/(8 N^4): N = 400 gives < 5e-13 of
    # the n = 1 term times 192 W/(pi^5 H) <= 0.63 W/H, far below the 1e-6 target.
    ratio = width_um / height_um
    n = _odd(max(401, int(60 * ratio) | 1))
    terms = np.tanh(n * np.pi / (2.0 * ratio)) / n**5
    return float(1.0 - 192.0 * ratio / np.pi**5 * terms[::-1].sum())


def pressure_gradient_over_viscosity(width_um: float, height_um: float, flow_rate_nl_s: float) -> float:
    """``G/mu = -(dp/dx)/mu`` in 1/(um s) that drives ``flow_rate_nl_s`` through the duct."""
    width_um = _positive("width_um", width_um)
    height_um = _positive("height_um", height_um)
    q_um3_s = _positive("flow_rate_nl_s", flow_rate_nl_s) * UM3_PER_NL
    return 12.0 * q_um3_s / (width_um**3 * height_um * _flow_rate_factor(width_um, height_um))


def _check_inside(name: str, value: np.ndarray, upper: float) -> None:
    if not np.all(np.isfinite(value)):
        raise ActintrackError(f"{name}: must be finite")
    # a tolerance of 1e-9 of the size accepts round-off of points computed as W - y
    tol = 1e-9 * upper
    if np.any(value < -tol) or np.any(value > upper + tol):
        bad = value[(value < -tol) | (value > upper + tol)].flat[0]
        raise ActintrackError(f"{name}: {bad:g} um lies outside the channel (0..{upper:g} um)")


def _n_terms(min_wall_distance: float, width: float, power: int) -> int:
    """Smallest odd N with the remainder bound below DUCT_RTOL (see module docstring).

    ``power`` is 3 for the velocity series and 2 for its y derivative.  The
    bound is written relative to the series' prefactor and the scale used in
    the criterion: 8/pi^3 / (1/8) = 64/pi^3 for u, 8/pi^2 / (1/2) = 16/pi^2 for du/dy.
    """
    prefactor = 64.0 / np.pi**3 if power == 3 else 16.0 / np.pi**2
    q = math.exp(-np.pi * min_wall_distance / width)
    n = 1
    while n < _MAX_TERMS:
        tail_sum = 1.0 / (4.0 * n * n) if power == 3 else 1.0 / (2.0 * n)
        if q < 1.0:
            tail_sum = min(tail_sum, 1.0 / ((n + 2) ** power * (1.0 - q * q)))
        if prefactor * q ** (n + 2) * tail_sum <= DUCT_RTOL:
            return n
        n = n + 2 if n < 64 else int(n * 1.25) | 1
    return _MAX_TERMS


def _cosh_ratio(n: np.ndarray, z: np.ndarray, width: float, height: float) -> np.ndarray:
    """``cosh(n pi (z - H/2)/W) / cosh(n pi H/(2W))`` without overflow."""
    a = np.abs(n[None, :] * np.pi * (z[:, None] - height / 2.0) / width)
    b = n[None, :] * np.pi * height / (2.0 * width)
    return np.exp(a - b) * (1.0 + np.exp(-2.0 * a)) / (1.0 + np.exp(-2.0 * b))


def _duct_series(y_um, z_um, width_um, height_um, flow_rate_nl_s, derivative: bool):
    width = _positive("width_um", width_um)
    height = _positive("height_um", height_um)
    g_over_mu = pressure_gradient_over_viscosity(width, height, flow_rate_nl_s)
    y, z = np.broadcast_arrays(np.asarray(y_um, dtype=float), np.asarray(z_um, dtype=float))
    shape = y.shape
    y, z = y.ravel(), z.ravel()
    _check_inside("y_um", y, width)
    _check_inside("z_um", z, height)
    y = np.clip(y, 0.0, width)
    z = np.clip(z, 0.0, height)
    wall_distance = np.minimum(z, height - z)
    on_wall = wall_distance <= 0.0  # u = 0 along the whole wall, so du/dy = 0 there too
    if derivative:
        result = 0.5 * g_over_mu * (width - 2.0 * y)
        prefactor = 4.0 * g_over_mu * width / np.pi**2
    else:
        result = 0.5 * g_over_mu * y * (width - y)
        prefactor = 4.0 * g_over_mu * width**2 / np.pi**3
    inner = ~on_wall
    if np.any(inner):
        n_max = _n_terms(float(wall_distance[inner].min()), width, 2 if derivative else 3)
        yi, zi = y[inner], z[inner]
        correction = np.zeros(yi.size)
        for start in range(1, n_max + 1, 2 * _TERM_CHUNK):
            n = np.arange(start, min(start + 2 * _TERM_CHUNK, n_max + 1), 2, dtype=float)
            rho = _cosh_ratio(n, zi, width, height)
            if derivative:
                modes = np.cos(np.outer(yi, n) * np.pi / width) / n**2
            else:
                modes = np.sin(np.outer(yi, n) * np.pi / width) / n**3
            correction += (modes * rho).sum(axis=1)
        result[inner] -= prefactor * correction
    result[on_wall] = 0.0
    result = result.reshape(shape)
    return float(result) if result.ndim == 0 else result


def duct_velocity(y_um, z_um, width_um, height_um, flow_rate_nl_s):
    """Velocity of pressure-driven flow in a rectangular duct.

    Parameters
    ----------
    y_um : float or array_like
        Distance from a side wall, ``0..width_um`` (um).
    z_um : float or array_like
        Distance from the bottom wall, ``0..height_um`` (um); broadcast with ``y_um``.
    width_um, height_um : float
        Channel width (along y) and height (along z), um.
    flow_rate_nl_s : float
        Volumetric flow rate, nL/s.

    Returns
    -------
    float or ndarray
        Velocity along the channel in um/s (no slip: zero on every wall).

    Raises
    ------
    ActintrackError
        For a point outside the channel or non-positive sizes or flow rate.
    """
    return _duct_series(y_um, z_um, width_um, height_um, flow_rate_nl_s, derivative=False)


def duct_shear_rate(y_um, z_um, width_um, height_um, flow_rate_nl_s):
    """``du/dy`` (1/s) of the duct flow, from the differentiated series.

    Same parameters as :func:`duct_velocity`.  Positive for ``y < W/2``,
    zero on the centre line, negative beyond it.
    """
    return _duct_series(y_um, z_um, width_um, height_um, flow_rate_nl_s, derivative=True)


def duct_max_velocity(z_um, width_um, height_um, flow_rate_nl_s) -> float:
    """Largest velocity at height ``z_um``: the centre line ``y = W/2`` (um/s)."""
    return float(duct_velocity(0.5 * float(width_um), z_um, width_um, height_um, flow_rate_nl_s))


def y_from_velocity(v_um_s, z_um, width_um, height_um, flow_rate_nl_s, side="lower"):
    """Invert the velocity profile at height ``z_um``: where does the flow move at ``v_um_s``?

    ``u(y)`` is symmetric about the centre line and increases monotonically
    from the wall to it, so each speed below the maximum has two solutions,
    ``y`` and ``W - y``.

    Parameters
    ----------
    v_um_s : float or array_like
        Flow speed(s) in um/s, ``0 <= v <= u(W/2, z)``.
    z_um, width_um, height_um, flow_rate_nl_s
        As for :func:`duct_velocity`.
    side : {"lower", "upper", "both"}
        ``"lower"``: the solution with ``y <= W/2`` (nearer the wall at y = 0);
        ``"upper"``: ``y >= W/2``; ``"both"``: a tuple ``(lower, upper)``.

    Returns
    -------
    float, ndarray or tuple
        ``y`` in um, to 1e-9 W.

    Raises
    ------
    ActintrackError
        For a negative or non-finite speed, a speed above the maximum at this
        height, or an unknown ``side``.
    """
    if side not in ("lower", "upper", "both"):
        raise ActintrackError(f"side: expected 'lower', 'upper' or 'both', got {side!r}")
    width = _positive("width_um", width_um)
    v = np.asarray(v_um_s, dtype=float)
    scalar = v.ndim == 0
    v = np.atleast_1d(v).ravel()
    u_max = duct_max_velocity(z_um, width, height_um, flow_rate_nl_s)
    if not np.all(np.isfinite(v)):
        raise ActintrackError("velocity: must be finite")
    if np.any(v < 0):
        raise ActintrackError(f"velocity: {v[v < 0][0]:g} um/s is negative; give the speed along the flow")
    # speeds within 1e-9 of the maximum are the centre line (round-off)
    too_fast = v > u_max * (1.0 + 1e-9)
    if np.any(too_fast):
        raise ActintrackError(f"velocity: {v[too_fast][0]:g} um/s exceeds the maximum {u_max:.6g} um/s "
                              f"of the profile at z = {float(z_um):g} um")
    # vectorised bisection on [0, W/2] (u is increasing there), then Newton polish with du/dy
    lo = np.zeros_like(v)
    hi = np.full_like(v, 0.5 * width)
    for _ in range(40):  # 2^-40 W/2 ~ 7e-11 W
        mid = 0.5 * (lo + hi)
        below = duct_velocity(mid, z_um, width, height_um, flow_rate_nl_s) < v
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    y = 0.5 * (lo + hi)
    for _ in range(2):
        slope = np.asarray(duct_shear_rate(y, z_um, width, height_um, flow_rate_nl_s))
        step = np.where(slope > 1e-12, (np.asarray(duct_velocity(y, z_um, width, height_um, flow_rate_nl_s)) - v)
                        / np.where(slope > 1e-12, slope, 1.0), 0.0)
        y = np.clip(y - step, lo - (hi - lo), hi + (hi - lo))
        y = np.clip(y, 0.0, 0.5 * width)
    lower = float(y[0]) if scalar else y
    upper = width - lower
    if side == "lower":
        return lower
    if side == "upper":
        return upper
    return lower, upper


def local_shear_rate(y_um, geometry: ChannelGeometry):
    """``du/dy`` (1/s) at channel position(s) ``y_um`` in the geometry's observation plane."""
    return geometry.shear_rate(y_um)


# --------------------------------------------------------------------------- stage record

STAGE_COLUMNS = ("time_s", "stage_x_um", "stage_y_um")


def read_stage_csv(path) -> pd.DataFrame:
    """Read a stage record: CSV with columns ``time_s, stage_x_um, stage_y_um``.

    The rows are sorted by time; the times must be finite and distinct.

    Raises
    ------
    ActintrackError
        When the file is missing, unreadable, lacks a column or has bad times.
    """
    path = Path(path)
    try:
        table = pd.read_csv(path)
    except FileNotFoundError:
        raise ActintrackError(f"{path}: no such stage file") from None
    except Exception as exc:  # pandas raises many types for a bad file
        raise ActintrackError(f"{path}: cannot read stage CSV ({exc.__class__.__name__})") from None
    return _validate_stage(table, str(path))


def _validate_stage(table: pd.DataFrame, name: str = "stage") -> pd.DataFrame:
    missing = [c for c in STAGE_COLUMNS if c not in table.columns]
    if missing:
        raise ActintrackError(f"{name}: missing column(s) {', '.join(missing)} (need {', '.join(STAGE_COLUMNS)})")
    table = table[list(STAGE_COLUMNS)].astype(float)
    if len(table) < 2:
        raise ActintrackError(f"{name}: needs at least two rows")
    if not np.all(np.isfinite(table["time_s"])):
        raise ActintrackError(f"{name}: time_s must be finite")
    table = table.sort_values("time_s", kind="stable").reset_index(drop=True)
    if np.any(np.diff(table["time_s"].to_numpy()) <= 0):
        raise ActintrackError(f"{name}: time_s values must be distinct")
    return table


def _interp_stage(stage: pd.DataFrame, column: str, time_s) -> np.ndarray:
    """Stage coordinate at the frame times, linear between records, NaN outside the record."""
    t = np.asarray(time_s, dtype=float)
    ts = stage["time_s"].to_numpy()
    values = np.interp(t, ts, stage[column].to_numpy())
    outside = ~np.isfinite(t) | (t < ts[0]) | (t > ts[-1])
    return np.where(outside, np.nan, values)


def channel_y_from_stage(time_s, image_y_um, stage: pd.DataFrame, stage_y_offset_um: float,
                         image_y_sign: float = 1.0) -> np.ndarray:
    """Position across the channel from the stage record and the image position.

    Assumed relation (all in um)::

        channel_y = stage_y_offset_um + stage_y(t) + image_y_sign * image_y

    ``stage_y_offset_um`` is the channel coordinate (distance from the side
    wall at y = 0) of the point that is imaged at ``image_y = 0`` when the
    stage reads ``stage_y = 0``; it is found once per experiment, for example
    by focusing on the wall.  ``image_y_sign`` is -1 when the stage's y axis
    points against the image's +y (image rows reversed, conventions.md).

    Parameters
    ----------
    time_s : array_like
        Frame times, s (the stage record is interpolated linearly; NaN outside it).
    image_y_um : array_like
        Centre-of-mass y in the image frame, um (``com_y_um`` of the frames table).
    stage : DataFrame
        Stage record (see :func:`read_stage_csv`).
    stage_y_offset_um : float
        The reference offset described above, um.
    image_y_sign : float
        +1 or -1.
    """
    if image_y_sign not in (1, -1, 1.0, -1.0):
        raise ActintrackError(f"image_y_sign: must be +1 or -1, got {image_y_sign!r}")
    stage = _validate_stage(stage)
    if not math.isfinite(float(stage_y_offset_um)):
        raise ActintrackError("stage_y_offset_um: must be finite")
    stage_y = _interp_stage(stage, "stage_y_um", time_s)
    return float(stage_y_offset_um) + stage_y + float(image_y_sign) * np.asarray(image_y_um, dtype=float)


def lab_x_velocity(time_s, image_x_um, stage: pd.DataFrame | None = None, image_x_sign: float = 1.0) -> np.ndarray:
    """Speed of the centre of mass along the flow in the lab frame, um/s.

    ``x_lab = stage_x(t) + image_x_sign * image_x``; its time derivative by
    central differences (one-sided at the ends).  Without a stage record the
    camera is taken as fixed.
    """
    t = np.asarray(time_s, dtype=float)
    x = float(image_x_sign) * np.asarray(image_x_um, dtype=float)
    if stage is not None:
        x = x + _interp_stage(_validate_stage(stage), "stage_x_um", t)
    if t.size < 2:
        return np.full(t.shape, np.nan)
    order = np.argsort(t, kind="stable")
    v = np.empty_like(x)
    v[order] = np.gradient(x[order], t[order])
    return v


def y_from_com_velocity(time_s, image_x_um, geometry: ChannelGeometry, stage: pd.DataFrame | None = None,
                        side: str = "lower", image_x_sign: float = 1.0) -> float:
    """Channel position from the mean speed of the centre of mass.

    A filament is advected at about the local flow speed, so inverting the
    profile at its mean lab-frame speed (a robust median of the frame-to-
    frame speeds) locates it across the channel; ``side`` chooses between
    the two mirror solutions (see :func:`y_from_velocity`).
    """
    v = lab_x_velocity(time_s, image_x_um, stage, image_x_sign)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ActintrackError("y-from-velocity: no finite centre-of-mass speed (need two or more timed frames)")
    speed = abs(float(np.median(v)))
    return float(y_from_velocity(speed, geometry.z_um, geometry.width_um, geometry.height_um,
                                 geometry.flow_rate_nl_s, side=side))


def shear_rate_along_track(frames: pd.DataFrame, geometry: ChannelGeometry, *, stage: pd.DataFrame | None = None,
                           stage_y_offset_um: float | None = None, image_y_sign: float = 1.0,
                           y_from_velocity_side: str | None = None, image_x_sign: float = 1.0) -> pd.DataFrame:
    """Channel position and local shear rate for every row of a frames table.

    Either ``stage`` with ``stage_y_offset_um`` (the usual case: the stage
    follows the filament, :func:`channel_y_from_stage`), or
    ``y_from_velocity_side`` (``"lower"``/``"upper"``) to place each
    filament from its mean speed (:func:`y_from_com_velocity`).

    Returns
    -------
    DataFrame
        Same index as ``frames``, columns ``channel_y_um``, ``flow_velocity_um_s``
        and ``shear_rate_s`` (du/dy, signed; NaN where the position is unknown
        or outside the channel).
    """
    for column in ("time_s", "filament", "com_x_um", "com_y_um"):
        if column not in frames.columns:
            raise ActintrackError(f"frames table: missing column {column!r}")
    y = np.full(len(frames), np.nan)
    if y_from_velocity_side is not None:
        for _, rows in frames.groupby("filament", sort=False):
            positions = frames.index.get_indexer(rows.index)
            ok = np.isfinite(rows["com_x_um"].to_numpy()) & np.isfinite(rows["time_s"].to_numpy())
            if ok.sum() < 2:
                continue
            y[positions] = y_from_com_velocity(rows["time_s"].to_numpy()[ok], rows["com_x_um"].to_numpy()[ok],
                                               geometry, stage, side=y_from_velocity_side,
                                               image_x_sign=image_x_sign)
    elif stage is not None:
        if stage_y_offset_um is None:
            raise ActintrackError("stage_y_offset_um: required with a stage record (channel y of the stage origin)")
        y = channel_y_from_stage(frames["time_s"], frames["com_y_um"], stage, stage_y_offset_um, image_y_sign)
    else:
        raise ActintrackError("shear rate: give a stage record with its y offset, or choose y-from-velocity")
    inside = np.isfinite(y) & (y >= 0) & (y <= geometry.width_um)
    velocity = np.full(len(frames), np.nan)
    shear = np.full(len(frames), np.nan)
    if np.any(inside):
        velocity[inside] = geometry.velocity(y[inside])
        shear[inside] = geometry.shear_rate(y[inside])
    return pd.DataFrame({"channel_y_um": y, "flow_velocity_um_s": velocity, "shear_rate_s": shear},
                        index=frames.index)


# --------------------------------------------------------------------------- mubar and c

def bending_rigidity(lp_um: float | None = None, temperature_c: float | None = None) -> float:
    """Bending rigidity ``B = kB T lp`` in SI units, N m^2 (= J m).

    Multiply by :data:`PN_UM2_PER_N_M2` for pN um^2 (17 um at 20 C gives
    6.88e-26 N m^2 = 0.0688 pN um^2). None: the default (:mod:`actintrack.defaults`).
    """
    _, lp_um, temperature_c, *_ = _with_defaults(None, lp_um, temperature_c, None, None, None)
    lp_um = _positive("lp_um", lp_um)
    kelvin = float(temperature_c) + _ZERO_CELSIUS_K
    if not kelvin > 0:
        raise ActintrackError(f"temperature_c: {temperature_c} C is below absolute zero")
    return BOLTZMANN_J_K * kelvin * lp_um * 1e-6


def slenderness_c(length_um, diameter_nm: float = 8.0):
    """Slenderness ``c = -ln(eps^2 e) = 2 ln(L/d) - 1`` with ``eps = d/L`` (positive)."""
    length = np.asarray(length_um, dtype=float)
    d_um = _positive("diameter_nm", diameter_nm) * 1e-3
    with np.errstate(divide="ignore", invalid="ignore"):
        c = -np.log((d_um / length) ** 2 * math.e)
    c = np.where(length > 0, c, np.nan)
    return float(c) if c.ndim == 0 else c


@dataclasses.dataclass(frozen=True)
class ElastoViscous:
    """Elasto-viscous number and slenderness with first-order uncertainties.

    Attributes (floats, or arrays for array inputs)
    ----------
    mubar, mubar_err : elasto-viscous number ``8 pi mu |shear| L^4 / B`` and its 1-sigma error.
    c, c_err : slenderness ``2 ln(L/d) - 1`` and its error.
    mubar_over_c, mubar_over_c_err : their ratio and its error (L enters both, so it is
        propagated through the ratio, not from the two errors).
    """

    mubar: float
    mubar_err: float
    c: float
    c_err: float
    mubar_over_c: float
    mubar_over_c_err: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    as_dict = deprecated_method("to_dict", "as_dict")


def _with_defaults(viscosity_pa_s, lp_um, temperature_c, diameter_nm, sigma_length_um, sigma_shear_rate_s):
    """The values given, the defaults (:mod:`actintrack.defaults`) for those left as None."""
    d = defaults
    pick = lambda value, default: default if value is None else value  # noqa: E731
    return (pick(viscosity_pa_s, d.VISCOSITY_PA_S), pick(lp_um, d.LP_UM), pick(temperature_c, d.TEMPERATURE_C),
            pick(diameter_nm, d.DIAMETER_NM), pick(sigma_length_um, d.SIGMA_LENGTH_UM),
            pick(sigma_shear_rate_s, d.SIGMA_SHEAR_RATE_S))


def elasto_viscous_number(length_um, shear_rate_s, viscosity_pa_s: float | None = None, lp_um: float | None = None,
                          temperature_c: float | None = None, diameter_nm: float | None = None,
                          sigma_length_um: float | None = None,
                          sigma_shear_rate_s: float | None = None) -> ElastoViscous:
    """Elasto-viscous number ``mubar = 8 pi mu |shear_rate| L^4 / B`` and ``c``, with errors.

    Parameters
    ----------
    length_um : float or array_like
        Contour length L, um.
    shear_rate_s : float or array_like
        Local shear rate, 1/s (its magnitude is used).
    viscosity_pa_s : float
        Solvent viscosity, Pa s (5.6 mPa s: 45.5 % sucrose at 20 C).
    lp_um, temperature_c : float
        Persistence length (um) and temperature (C) giving ``B = kB T lp``.
    diameter_nm : float
        Filament diameter for ``c``, nm.
    sigma_length_um, sigma_shear_rate_s : float
        1-sigma uncertainties of L and of the shear rate, independent.

    A value left out (None) is the default of :mod:`actintrack.defaults` (those
    of :class:`actintrack.flow.Physics` and :class:`~actintrack.flow.Flow`).

    Notes
    -----
    First-order propagation: ``mubar ~ L^4 |shear|`` so
    ``sigma_mubar/mubar = sqrt((4 sigma_L/L)^2 + (sigma_shear/shear)^2)``;
    ``sigma_c = 2 sigma_L/L``; ``d ln(mubar/c)/d ln L = 4 - 2/c``, so
    ``sigma_(mubar/c)/(mubar/c) = sqrt(((4 - 2/c) sigma_L/L)^2 + (sigma_shear/shear)^2)``.
    """
    viscosity_pa_s, lp_um, temperature_c, diameter_nm, sigma_length_um, sigma_shear_rate_s = _with_defaults(
        viscosity_pa_s, lp_um, temperature_c, diameter_nm, sigma_length_um, sigma_shear_rate_s)
    length = np.asarray(length_um, dtype=float)
    shear = np.abs(np.asarray(shear_rate_s, dtype=float))
    mu = _positive("viscosity", viscosity_pa_s)
    b_si = bending_rigidity(lp_um, temperature_c)
    if sigma_length_um < 0 or sigma_shear_rate_s < 0:
        raise ActintrackError("uncertainties must be non-negative")
    with np.errstate(divide="ignore", invalid="ignore"):
        length = np.where(length > 0, length, np.nan)
        mubar = 8.0 * np.pi * mu * shear * (length * 1e-6) ** 4 / b_si
        c = np.asarray(slenderness_c(length, diameter_nm))
        rel_l = sigma_length_um / length
        rel_g = np.where(shear > 0, sigma_shear_rate_s / shear, np.inf)
        mubar_err = mubar * np.hypot(4.0 * rel_l, rel_g)
        ratio = mubar / c
        ratio_err = np.abs(ratio) * np.hypot((4.0 - 2.0 / c) * rel_l, rel_g)
        c_err = 2.0 * rel_l
    # a zero shear rate has mubar = 0 exactly; its error is then sigma_shear * dmubar/dshear
    zero = shear == 0
    if np.any(zero):
        per_rate = 8.0 * np.pi * mu * (length * 1e-6) ** 4 / b_si
        mubar_err = np.where(zero, per_rate * sigma_shear_rate_s, mubar_err)
        ratio_err = np.where(zero, per_rate * sigma_shear_rate_s / c, ratio_err)

    def out(a):
        a = np.asarray(a, dtype=float)
        return float(a) if a.ndim == 0 else a

    return ElastoViscous(out(mubar), out(mubar_err), out(c), out(c_err), out(ratio), out(ratio_err))


def add_flow_columns(frames: pd.DataFrame, shear_rate_s, *, length_um: float | None = None,
                     viscosity_pa_s: float | None = None, lp_um: float | None = None,
                     temperature_c: float | None = None, diameter_nm: float | None = None,
                     sigma_length_um: float | None = None, sigma_shear_rate_s: float | None = None) -> pd.DataFrame:
    """Return a copy of a frames table with strain, mubar, mubar/c and their errors.

    Parameters
    ----------
    frames : DataFrame
        A frames table (needs ``time_s``, ``filament``; ``length_um`` and
        ``status`` when ``length_um`` is not given).
    shear_rate_s : float or array_like
        The shear rate, 1/s: one value, or one per row (e.g. the
        ``shear_rate_s`` of :func:`shear_rate_along_track`). Magnitudes are used.
    length_um : float, optional
        Contour length for mubar. By default each filament's median
        ``length_um`` over its rows with status ``ok``: mubar is a property
        of the filament, not of a frame's momentary shape.
    viscosity_pa_s, lp_um, temperature_c, diameter_nm, sigma_length_um, sigma_shear_rate_s
        As for :func:`elasto_viscous_number`.

    Returns
    -------
    DataFrame
        With :data:`FLOW_COLUMNS` added (``strain`` overwritten):

        - ``strain = int_0^t |shear_rate| dt`` per filament: ``shear_rate * time_s``
          for a constant rate, the trapezoid integral (from the first frame, plus
          ``|rate_0| * t_0`` before it) when it varies;
        - ``strain_err = sigma_shear * time_s``: the shear-rate error comes from
          the channel position and flow rate, so it is treated as systematic
          (fully correlated from frame to frame);
        - ``mubar``, ``c``, ``mubar_over_c`` and their ``*_err`` per row.
    """
    if "time_s" not in frames.columns or "filament" not in frames.columns:
        raise ActintrackError("frames table: needs columns time_s and filament")
    out = frames.copy()
    if np.ndim(shear_rate_s) > 0 and np.size(shear_rate_s) not in (1, len(out)):
        raise ActintrackError(f"shear_rate_s: expected one value or {len(out)}, got {np.size(shear_rate_s)}")
    rate = np.abs(np.broadcast_to(np.asarray(shear_rate_s, dtype=float).ravel() if np.ndim(shear_rate_s) else
                                  np.asarray(shear_rate_s, dtype=float), (len(out),)).astype(float))
    out["shear_rate_s"] = rate
    time = out["time_s"].to_numpy(dtype=float)
    strain = np.full(len(out), np.nan)
    length = np.full(len(out), np.nan)
    for _, rows in out.groupby("filament", sort=False):
        positions = out.index.get_indexer(rows.index)
        t = time[positions]
        g = rate[positions]
        ok = np.isfinite(t) & np.isfinite(g)
        if np.any(ok):
            idx = positions[ok][np.argsort(t[ok], kind="stable")]
            ts, gs = time[idx], rate[idx]
            increments = 0.5 * (gs[1:] + gs[:-1]) * np.diff(ts)
            strain[idx] = gs[0] * ts[0] + np.concatenate([[0.0], np.cumsum(increments)])
        if length_um is None:
            if "length_um" not in out.columns:
                raise ActintrackError("frames table: no length_um column; give length_um")
            good = rows
            if "status" in rows.columns:
                good = rows[rows["status"] == "ok"]
            values = good["length_um"].to_numpy(dtype=float)
            values = values[np.isfinite(values)]
            length[positions] = np.median(values) if values.size else np.nan
        else:
            length[positions] = _positive("length_um", length_um)
    viscosity_pa_s, lp_um, temperature_c, diameter_nm, sigma_length_um, sigma_shear_rate_s = _with_defaults(
        viscosity_pa_s, lp_um, temperature_c, diameter_nm, sigma_length_um, sigma_shear_rate_s)
    numbers = elasto_viscous_number(length, rate, viscosity_pa_s, lp_um, temperature_c, diameter_nm,
                                    sigma_length_um, sigma_shear_rate_s)
    out["strain"] = strain
    out["strain_err"] = sigma_shear_rate_s * np.abs(time)
    for name in ("mubar", "mubar_err", "c", "c_err", "mubar_over_c", "mubar_over_c_err"):
        out[name] = np.asarray(getattr(numbers, name), dtype=float)
    return out
