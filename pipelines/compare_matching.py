"""The experiment's dimensionless numbers for matched simulations (``actintrack compare``).

:func:`measure_length` (median contour length of the ok frames),
:func:`shear_rate_from_channel` (du/dy of the duct flow at the filament),
:func:`match_parameters` (mubar, c, mubar/c and lp/L with 1-sigma errors and
the regime theory expects) and :func:`child_seeds` (the simulations' seeds).
See docs/compare.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from actintrack.deprecation import deprecated_method, deprecated_property
from actintrack.errors import ActintrackError
from actintrack.flow import Physics

from .compare_scores import _ok_rows

__all__ = ["MatchedParameters", "measure_length", "shear_rate_from_channel", "match_parameters", "child_seeds",
           "parameters_table"]


@dataclass(frozen=True)
class MatchedParameters:
    """The experiment's dimensionless numbers, with 1-sigma uncertainties.

    Lengths in um, shear rate in 1/s, B in pN um^2; ``mubar``, ``c``, ``lp_over_l``
    dimensionless. ``shear_source`` says where the shear rate came from
    (``{"kind": "given"}`` or the channel, flow rate and position).
    """

    length_um: float
    length_err_um: float
    length_n_frames: int
    shear_rate_s: float
    shear_rate_err_s: float
    shear_source: dict
    viscosity_pa_s: float
    lp_um: float
    diameter_nm: float
    temperature_c: float
    bending_rigidity_pn_um2: float
    mubar: float
    mubar_err: float
    c: float
    c_err: float
    mubar_over_c: float
    mubar_over_c_err: float
    lp_over_l: float
    lp_over_l_err: float
    c_mode_threshold_mubar_over_c: float
    uturn_threshold_mubar_over_c: float
    expected_regime: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    as_dict = deprecated_method("to_dict", "as_dict")
    #: Deprecated name of ``lp_over_l`` (one spelling: docs/vocabulary.md).
    lp_over_L = deprecated_property("lp_over_l", "lp_over_L")


# ---------------------------------------------------------------- experiment parameters
def measure_length(frames: pd.DataFrame, *, filament: int = 0, sigma_length_um: float = 0.5,
                   label: str = "movie") -> tuple[float, float, int]:
    """Contour length L (um) of a filament: median over its ok frames, with its 1-sigma error.

    The error combines in quadrature ``sigma_length_um`` (the systematic
    uncertainty of the ends' positions, 0.5 um in the paper) and the
    statistical error of the median, ``1.2533 * 1.4826 MAD / sqrt(n)``.

    Returns
    -------
    (length_um, length_err_um, n_frames)
    """
    df = _ok_rows(frames, label, filament)
    values = df["length_um"].to_numpy(dtype=float)
    if values.size == 0:
        raise ActintrackError(f"{label}: no frame with status ok for filament {filament}; cannot measure L")
    median = float(np.median(values))
    mad = float(np.median(np.abs(values - median)))
    stat = 1.2533 * 1.4826 * mad / math.sqrt(values.size)
    return median, math.hypot(sigma_length_um, stat), int(values.size)


def shear_rate_from_channel(*, width_um: float, height_um: float, z_um: float, flow_rate_nl_s: float,
                            y_um: float, sigma_shear_rate_s: float = 0.1,
                            sigma_y_um: float = 0.0) -> tuple[float, float, dict]:
    """Local shear rate du/dy (1/s) at ``y_um`` across the channel, its error and its source.

    The error is ``sigma_shear_rate_s`` and ``|d2u/dy2| sigma_y_um`` in quadrature.
    """
    from actintrack.shear import ChannelGeometry

    geometry = ChannelGeometry(width_um=width_um, height_um=height_um, z_um=z_um, flow_rate_nl_s=flow_rate_nl_s)
    if not (math.isfinite(y_um) and 0 < y_um < width_um):
        raise ActintrackError(f"y_um {y_um!r}: must lie inside the channel, 0 < y < {width_um} um", parameter="y_um")
    rate = float(geometry.shear_rate(y_um))
    err = float(sigma_shear_rate_s)
    if sigma_y_um > 0:
        h = min(0.5, 0.25 * min(y_um, width_um - y_um))
        curvature = (float(geometry.shear_rate(y_um + h)) - float(geometry.shear_rate(y_um - h))) / (2 * h)
        err = math.hypot(err, curvature * sigma_y_um)
    source = {"kind": "channel", "width_um": width_um, "height_um": height_um, "z_um": z_um,
              "flow_rate_nl_s": flow_rate_nl_s, "y_um": y_um, "sigma_y_um": sigma_y_um,
              "velocity_um_s": float(geometry.velocity(y_um))}
    return rate, err, source


def match_parameters(length_um: float, length_err_um: float, length_n_frames: int, shear_rate_s: float,
                     shear_rate_err_s: float, shear_source: dict, params: Physics) -> MatchedParameters:
    """mubar, c, mubar/c and lp/L of the experiment, with errors (:mod:`actintrack.shear`)."""
    from actintrack.shear import PN_UM2_PER_N_M2, bending_rigidity, elasto_viscous_number
    from actintrack.theory import c_mode_threshold, uturn_threshold_mubar_over_c

    if not (math.isfinite(shear_rate_s) and shear_rate_s != 0):
        raise ActintrackError(f"shear rate {shear_rate_s!r} 1/s: must be a non-zero number")
    ev = elasto_viscous_number(length_um, shear_rate_s, params.viscosity_pa_s, params.lp_um,
                               params.temperature_c, params.diameter_nm, length_err_um, shear_rate_err_s)
    b = bending_rigidity(params.lp_um, params.temperature_c) * PN_UM2_PER_N_M2
    lp_over_l = params.lp_um / length_um
    lp_over_l_err = lp_over_l * math.hypot(params.sigma_lp_um / params.lp_um, length_err_um / length_um)
    c1 = c_mode_threshold(ev.c)
    c2 = uturn_threshold_mubar_over_c(ev.c)
    ratio = ev.mubar_over_c
    expected = "tumble" if ratio < c1 else ("C" if ratio < c2 else "U")
    return MatchedParameters(
        length_um=length_um, length_err_um=length_err_um, length_n_frames=length_n_frames,
        shear_rate_s=shear_rate_s, shear_rate_err_s=shear_rate_err_s, shear_source=shear_source,
        viscosity_pa_s=params.viscosity_pa_s, lp_um=params.lp_um, diameter_nm=params.diameter_nm,
        temperature_c=params.temperature_c, bending_rigidity_pn_um2=b,
        mubar=ev.mubar, mubar_err=ev.mubar_err, c=ev.c, c_err=ev.c_err, mubar_over_c=ratio,
        mubar_over_c_err=ev.mubar_over_c_err, lp_over_l=lp_over_l, lp_over_l_err=lp_over_l_err,
        c_mode_threshold_mubar_over_c=c1, uturn_threshold_mubar_over_c=c2, expected_regime=expected)


def child_seeds(base_seed: int, n: int) -> list[int]:
    """Seeds of the runs: one 32-bit word from each child of ``SeedSequence(base_seed)``."""
    return [int(child.generate_state(1)[0]) for child in np.random.SeedSequence(int(base_seed)).spawn(int(n))]


def parameters_table(matched: MatchedParameters) -> pd.DataFrame:
    """The matched parameters as rows of (quantity, value, error, unit)."""
    m = matched
    rows = [
        ("contour length L", m.length_um, m.length_err_um, "um"),
        ("local shear rate", m.shear_rate_s, m.shear_rate_err_s, "1/s"),
        ("viscosity", m.viscosity_pa_s, float("nan"), "Pa s"),
        ("persistence length lp", m.lp_um, float("nan"), "um"),
        ("diameter d", m.diameter_nm, float("nan"), "nm"),
        ("temperature", m.temperature_c, float("nan"), "C"),
        ("bending rigidity B = kB T lp", m.bending_rigidity_pn_um2, float("nan"), "pN um^2"),
        ("elasto-viscous number mubar", m.mubar, m.mubar_err, ""),
        ("slenderness c", m.c, m.c_err, ""),
        ("mubar / c", m.mubar_over_c, m.mubar_over_c_err, ""),
        ("lp / L", m.lp_over_l, m.lp_over_l_err, ""),
        ("C-buckling threshold mubar/c (at c)", m.c_mode_threshold_mubar_over_c, float("nan"), ""),
        ("U-turn threshold mubar/c (J-shape model, at c)", m.uturn_threshold_mubar_over_c, float("nan"), ""),
    ]
    df = pd.DataFrame(rows, columns=["quantity", "value", "error", "unit"])
    return df
