"""The flow and the physics of a run: one record each, and the shear rate they give.

:class:`Physics` (viscosity, persistence length, temperature, diameter and the
uncertainties that go into mubar) and :class:`Flow` (where the shear rate comes
from: a constant, or the channel's duct flow at the filament's position) are
the records that ``process``, ``batch``, ``compare`` and ``sweep`` hold; the
campaign files' keys are their field names. :func:`flow_columns` adds
``shear_rate_s``, ``strain``, ``mubar``, ``c``, ``mubar_over_c`` (and their
``*_err``, and ``channel_y_um``, ``flow_velocity_um_s`` for a channel flow) to a
frames table. Defaults: :mod:`actintrack.defaults`, nowhere else. Errors name the
fields (``viscosity_pa_s``), which the command line shows as its flags.

The sources of the shear rate and what each assumes: docs/flow.md; the names
of every concept (fields, keys, columns): docs/vocabulary.md.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from . import defaults
from .errors import ActintrackError

__all__ = ["Physics", "Flow", "SHEAR_SOURCES", "FlowPlan", "flow_columns", "records_from_mapping",
           "DEPRECATED_KEYS", "PHYSICS_FIELDS", "FLOW_FIELDS"]

#: How the shear rate of a run is known (:attr:`Flow.source`); None: it is not.
SHEAR_SOURCES = {
    "constant": "given shear rate (shear_rate_s)",
    "channel_y": "duct flow at a fixed position across the channel (y_um)",
    "stage": "duct flow at the position from the stage record (stage_csv, stage_y_offset_um)",
    "velocity": "duct flow at the position where the flow moves at the filament's speed (y_from_velocity)",
}


def _number(name: str, value) -> float:
    if isinstance(value, bool):
        raise ActintrackError(f"{name} {value!r}: expected a number", parameter=name)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{name} {value!r}: expected a number", parameter=name) from None
    if not math.isfinite(value):
        raise ActintrackError(f"{name} {value}: must be a finite number", parameter=name)
    return value


def _positive(name: str, value) -> float:
    value = _number(name, value)
    if value <= 0:
        raise ActintrackError(f"{name} {value:g}: must be a positive number", parameter=name)
    return value


def _not_negative(name: str, value) -> float:
    value = _number(name, value)
    if value < 0:
        raise ActintrackError(f"{name} {value:g}: must be >= 0", parameter=name)
    return value


@dataclass(frozen=True)
class Physics:
    """The filament's and the solvent's physics: what turns a shape and a shear rate into mubar.

    Attributes
    ----------
    viscosity_pa_s : float
        Solvent viscosity, Pa s (5.6e-3: the paper's 45.5 % sucrose at 20 C).
    lp_um : float
        Persistence length, um (17: phalloidin-stabilised actin); the
        bending rigidity is ``B = kB T lp``.
    temperature_c : float
        Temperature, degrees Celsius.
    diameter_nm : float
        Filament diameter, nm, for the slenderness ``c = -ln(eps^2 e)``,
        ``eps = d / L`` (8 for actin).
    sigma_length_um : float
        1-sigma uncertainty of the contour length L, um, propagated into
        ``mubar_err`` (0.5, the paper's).
    sigma_lp_um : float
        1-sigma uncertainty of lp, um, for the error of lp/L (17 +- 1 um).

    Examples
    --------
    >>> Physics().viscosity_pa_s
    0.0056
    >>> Physics(lp_um=10.0).validate()
    """

    viscosity_pa_s: float = defaults.VISCOSITY_PA_S
    lp_um: float = defaults.LP_UM
    temperature_c: float = defaults.TEMPERATURE_C
    diameter_nm: float = defaults.DIAMETER_NM
    sigma_length_um: float = defaults.SIGMA_LENGTH_UM
    sigma_lp_um: float = defaults.SIGMA_LP_UM

    def validate(self) -> None:
        """Raise :class:`ActintrackError`, naming the field, for a value no run can use."""
        _positive("viscosity_pa_s", self.viscosity_pa_s)
        _positive("lp_um", self.lp_um)
        _positive("diameter_nm", self.diameter_nm)
        if not _number("temperature_c", self.temperature_c) > -273.15:
            raise ActintrackError(f"temperature_c {self.temperature_c}: below absolute zero", parameter="temperature_c")
        _not_negative("sigma_length_um", self.sigma_length_um)
        _not_negative("sigma_lp_um", self.sigma_lp_um)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Flow:
    """Where the local shear rate comes from: a constant, or the channel's duct flow at the filament.

    Give ``shear_rate_s`` (a constant), or ``flow_rate_nl_s`` with the
    channel and one way of placing the filament across it (``y_um``, the
    stage record ``stage_csv`` + ``stage_y_offset_um``, or
    ``y_from_velocity``), or neither (no shear rate: strain and mubar NaN).

    Attributes
    ----------
    shear_rate_s : float or None
        A constant shear rate, 1/s (>= 0; the sense of the flow is the
        frame's, see ``ProcessParams.flow_direction``).
    flow_rate_nl_s : float or None
        Volumetric flow rate through the channel, nL/s.
    width_um, height_um : float
        Channel width W (along the shear gradient, y) and height H (along the
        optical axis), um. Default: the paper's 150 x 500 um.
    z_um : float
        Height of the focal plane above the bottom wall, um (default 150).
    y_um : float or None
        Fixed distance of the filament from the side wall, um (0..W).
    stage_csv : str or None
        Stage record (CSV: ``time_s, stage_x_um, stage_y_um`` on the movie's
        clock). With ``stage_y_offset_um`` it places the filament; with
        ``y_from_velocity`` it gives the stage's motion along the flow.
    stage_y_offset_um : float or None
        Channel y (um from the side wall) imaged at output ``y = 0`` when
        the stage reads ``stage_y = 0``.
    image_y_sign : {1, -1}
        -1 when the stage's y axis points against the output frame's +y.
    y_from_velocity : {"lower", "upper"} or None
        Place each filament where the duct flow moves at its median speed,
        on this side of the centre line (|du/dy| is the same on both).
    sigma_shear_rate_s : float
        1-sigma uncertainty of the shear rate, 1/s, for ``strain_err`` and
        ``mubar_err`` (0.1).
    sigma_y_um : float
        1-sigma uncertainty of ``y_um``, um, propagated through du/dy (0).

    Examples
    --------
    >>> Flow(shear_rate_s=2.0).source
    'constant'
    >>> Flow(flow_rate_nl_s=5.0, y_um=40.0).source
    'channel_y'
    >>> Flow().source is None
    True
    """

    shear_rate_s: float | None = None
    flow_rate_nl_s: float | None = None
    width_um: float = defaults.WIDTH_UM
    height_um: float = defaults.HEIGHT_UM
    z_um: float = defaults.Z_UM
    y_um: float | None = None
    stage_csv: str | None = None
    stage_y_offset_um: float | None = None
    image_y_sign: int = 1
    y_from_velocity: str | None = None
    sigma_shear_rate_s: float = defaults.SIGMA_SHEAR_RATE_S
    sigma_y_um: float = 0.0

    def __post_init__(self):
        if isinstance(self.stage_csv, Path):  # a path, recorded as text
            object.__setattr__(self, "stage_csv", str(self.stage_csv))

    @property
    def source(self) -> str | None:
        """Which of :data:`SHEAR_SOURCES` applies (None: no shear rate); meaningful once valid."""
        if self.shear_rate_s is not None:
            return "constant"
        if self.flow_rate_nl_s is None:
            return None
        if self.y_um is not None:
            return "channel_y"
        if self.y_from_velocity is not None:
            return "velocity"
        if self.stage_y_offset_um is not None:
            return "stage"
        return None

    def geometry(self):
        """The :class:`actintrack.shear.ChannelGeometry` (needs ``flow_rate_nl_s``)."""
        from .shear import ChannelGeometry

        return ChannelGeometry(width_um=self.width_um, height_um=self.height_um, z_um=self.z_um,
                               flow_rate_nl_s=self.flow_rate_nl_s)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        """Raise :class:`ActintrackError`, naming the fields, for a combination no run can use."""
        placing = [(name, value) for name, value in (
            ("y_um", self.y_um), ("stage_csv", self.stage_csv),
            ("stage_y_offset_um", self.stage_y_offset_um), ("y_from_velocity", self.y_from_velocity))
            if value is not None]
        if self.shear_rate_s is not None:
            rate = _number("shear_rate_s", self.shear_rate_s)
            if rate < 0:
                raise ActintrackError(f"shear_rate_s {rate:g}: must be >= 0 (the sense of the flow is "
                                      "flow_direction and gradient_sign)", parameter="shear_rate_s")
            if self.flow_rate_nl_s is not None or placing:
                other = "flow_rate_nl_s" if self.flow_rate_nl_s is not None else placing[0][0]
                raise ActintrackError(f"shear_rate_s and {other}: give either a constant shear rate or the "
                                      "channel flow, not both", parameter="shear_rate_s")
        if self.flow_rate_nl_s is None:
            if placing:
                raise ActintrackError(f"{placing[0][0]}: places the filament in the channel flow; give "
                                      "flow_rate_nl_s (and the channel's width_um, height_um, z_um)",
                                      parameter=placing[0][0])
        else:
            self._validate_channel(placing)
        if self.image_y_sign not in (1, -1):
            raise ActintrackError(f"image_y_sign {self.image_y_sign!r}: expected 1 or -1", parameter="image_y_sign")
        _not_negative("sigma_shear_rate_s", self.sigma_shear_rate_s)
        _not_negative("sigma_y_um", self.sigma_y_um)

    def _validate_channel(self, placing) -> None:
        _positive("flow_rate_nl_s", self.flow_rate_nl_s)
        width = _positive("width_um", self.width_um)
        height = _positive("height_um", self.height_um)
        z = _number("z_um", self.z_um)
        if not 0.0 <= z <= height:
            raise ActintrackError(f"z_um {z:g}: outside the channel (the focal plane lies at 0..{height:g} um)",
                                  parameter="z_um")
        if self.stage_y_offset_um is not None:
            _number("stage_y_offset_um", self.stage_y_offset_um)
            if self.stage_csv is None:
                raise ActintrackError("stage_y_offset_um: needs the stage record stage_csv",
                                      parameter="stage_y_offset_um")
        if self.y_um is not None:
            if len(placing) > 1:
                raise ActintrackError(f"y_um and {placing[1][0]}: give one way of placing the filament in the "
                                      "channel", parameter="y_um")
            y = _number("y_um", self.y_um)
            if not 0.0 <= y <= width:
                raise ActintrackError(f"y_um {y:g}: outside the channel (0..{width:g} um from the wall)",
                                      parameter="y_um")
        elif self.y_from_velocity is not None:
            if self.y_from_velocity not in ("lower", "upper"):
                raise ActintrackError(f"y_from_velocity {self.y_from_velocity!r}: expected 'lower' or 'upper' "
                                      "(the side of the centre line)", parameter="y_from_velocity")
            if self.stage_y_offset_um is not None:
                raise ActintrackError("y_from_velocity and stage_y_offset_um: give one way of placing the "
                                      "filament (with y_from_velocity the stage record only adds the stage's "
                                      "motion along the flow)", parameter="y_from_velocity")
        elif self.stage_csv is not None:
            if self.stage_y_offset_um is None:
                raise ActintrackError("stage_csv: give stage_y_offset_um (the channel y of the stage origin) to "
                                      "place the filament, or y_from_velocity", parameter="stage_csv")
        else:
            raise ActintrackError("flow_rate_nl_s: say where the filament is in the channel: stage_csv with "
                                  "stage_y_offset_um, y_from_velocity, or y_um", parameter="flow_rate_nl_s")


PHYSICS_FIELDS = tuple(f.name for f in dataclasses.fields(Physics))
FLOW_FIELDS = tuple(f.name for f in dataclasses.fields(Flow))

#: Names used before one vocabulary was chosen -> the field they mean (accepted with a DeprecationWarning).
DEPRECATED_KEYS = {
    "viscosity": "viscosity_pa_s",
    "shear_rate": "shear_rate_s",
    "sigma_shear_rate": "sigma_shear_rate_s",
}


def canonical_key(key: str, where: str = "") -> str:
    """``key`` in the one vocabulary: a deprecated alias becomes its field, with a DeprecationWarning.

    Examples
    --------
    >>> import warnings
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     canonical_key("viscosity")
    'viscosity_pa_s'
    >>> canonical_key("lp_um")
    'lp_um'
    """
    if key in DEPRECATED_KEYS:
        new = DEPRECATED_KEYS[key]
        warnings.warn(f"{where + ': ' if where else ''}{key!r} is deprecated: write {new!r}",
                      DeprecationWarning, stacklevel=3)
        return new
    return key


def records_from_mapping(values: Mapping, *, base_flow: Flow | None = None,
                         base_physics: Physics | None = None) -> tuple[Flow, Physics]:
    """The :class:`Flow` and :class:`Physics` of a flat mapping of their fields (others are ignored).

    Keys are field names (deprecated aliases are accepted, with a warning);
    the records are not validated here (call ``validate``).

    Examples
    --------
    >>> flow, physics = records_from_mapping({"shear_rate_s": 2.0, "lp_um": 10.0, "label": "x"})
    >>> flow.shear_rate_s, physics.lp_um, physics.viscosity_pa_s
    (2.0, 10.0, 0.0056)
    """
    flow_values, physics_values = {}, {}
    for key, value in values.items():
        key = canonical_key(str(key))
        if key in FLOW_FIELDS:
            flow_values[key] = value
        elif key in PHYSICS_FIELDS:
            physics_values[key] = value
    flow = dataclasses.replace(base_flow or Flow(), **flow_values)
    physics = dataclasses.replace(base_physics or Physics(), **physics_values)
    return flow, physics


# ------------------------------------------------------------------ the shear rate of a frames table
@dataclass
class FlowPlan:
    """How one run finds its shear rate, checked (and the stage record read) before any frame is processed."""

    flow: Flow
    stage: object = None  # DataFrame of the stage record
    stage_info: dict | None = None

    @property
    def source(self) -> str | None:
        return self.flow.source

    @classmethod
    def prepare(cls, flow: Flow, length_unit: str, frame_interval_s) -> "FlowPlan":
        """Check ``flow`` against the movie's calibration; read the stage record.

        Raises
        ------
        ActintrackError
            A channel flow with lengths in px, a stage record or
            ``y_from_velocity`` without frame times, an unreadable stage record.
        """
        source = flow.source
        if source is None:
            return cls(flow)
        if length_unit != "um" and source != "constant":
            raise ActintrackError("flow_rate_nl_s: the channel flow needs positions in um; give the pixel size",
                                  parameter="flow_rate_nl_s")
        if source in ("stage", "velocity") and frame_interval_s is None:
            name = "y_from_velocity" if source == "velocity" else "stage_csv"
            raise ActintrackError(f"{name}: needs the frame times, and the movie has no frame interval; give "
                                  "frame_interval", parameter=name)
        stage = info = None
        if flow.stage_csv is not None:
            from .shear import read_stage_csv
            from .tables import file_checksum

            stage_path = Path(flow.stage_csv)
            stage = read_stage_csv(stage_path)
            info = {"path": str(stage_path.resolve()), "checksum": file_checksum(stage_path),
                    "n_records": int(len(stage)),
                    "time_range_s": [float(stage["time_s"].iloc[0]), float(stage["time_s"].iloc[-1])]}
        return cls(flow, stage, info)


def _nan_track(index):
    import numpy as np
    import pandas as pd

    nan = np.full(len(index), np.nan)
    return pd.DataFrame({"channel_y_um": nan, "flow_velocity_um_s": nan, "shear_rate_s": nan}, index=index)


def _nanmedian(values) -> float:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def _local_rates(frames_df, plan: FlowPlan, warnings_out: list):
    """The shear rate of every row (a number or an array) and the position columns (or None)."""
    import numpy as np
    import pandas as pd

    from .shear import shear_rate_along_track

    flow = plan.flow
    if plan.source == "constant":
        return float(flow.shear_rate_s), None
    geometry = flow.geometry()
    if plan.source == "channel_y":
        n = len(frames_df)
        position = pd.DataFrame({"channel_y_um": np.full(n, float(flow.y_um)),
                                 "flow_velocity_um_s": np.full(n, float(geometry.velocity(flow.y_um)))},
                                index=frames_df.index)
        return float(geometry.shear_rate(flow.y_um)), position
    if plan.source == "stage":
        track = shear_rate_along_track(frames_df, geometry, stage=plan.stage,
                                       stage_y_offset_um=flow.stage_y_offset_um, image_y_sign=flow.image_y_sign)
    else:
        # One filament at a time, so that one whose speed cannot be inverted (debris flowing
        # faster than the flow's maximum, a tracking glitch) leaves NaN for itself only.
        parts = []
        for filament, rows in frames_df.groupby("filament", sort=True):
            try:
                parts.append(shear_rate_along_track(rows, geometry, stage=plan.stage,
                                                    y_from_velocity_side=flow.y_from_velocity))
            except ActintrackError as exc:
                warnings_out.append(f"filament {int(filament)}: no position from its speed ({exc})")
                parts.append(_nan_track(rows.index))
        track = pd.concat(parts).reindex(frames_df.index) if parts else _nan_track(frames_df.index)
    return track["shear_rate_s"].to_numpy(dtype=float), track[["channel_y_um", "flow_velocity_um_s"]]


def flow_columns(frames_df, plan: FlowPlan, physics: Physics, length_unit: str = "um"):
    """The frames table with the flow columns, and what meta.json records of them (``flow``).

    Rows whose position is unknown keep NaN flow columns; with lengths in px
    a constant rate fills ``strain`` only. See docs/flow.md.

    Examples
    --------
    >>> import pandas as pd
    >>> frames = pd.DataFrame({"frame": [0, 1], "time_s": [0.0, 0.5], "filament": [0, 0],
    ...                        "status": ["ok", "ok"], "length_um": [10.0, 10.0], "strain": [float("nan")] * 2})
    >>> out, info = flow_columns(frames, FlowPlan(Flow(shear_rate_s=2.0)), Physics())
    >>> out["strain"].tolist(), info["source"]
    ([0.0, 1.0], 'constant')
    """
    import numpy as np

    if plan.source is None:
        return frames_df, {"source": None, "note": "no shear rate given: strain and mubar are NaN"}
    flow = plan.flow
    info: dict = {"source": plan.source, "description": SHEAR_SOURCES[plan.source]}
    if plan.stage_info is not None:
        info["stage_record"] = plan.stage_info
    if length_unit != "um":  # only a constant rate gets here (see FlowPlan.prepare)
        info["shear_rate_s"] = float(flow.shear_rate_s)
        info["note"] = "lengths in px: strain only (strain = shear_rate_s x time_s); no mubar"
        out = frames_df.copy()
        out["strain"] = float(flow.shear_rate_s) * out["time_s"].to_numpy(dtype=float)
        return out, info
    from .shear import add_flow_columns

    found_warnings: list = []
    rate, position = _local_rates(frames_df, plan, found_warnings)
    out = add_flow_columns(frames_df, rate, viscosity_pa_s=physics.viscosity_pa_s, lp_um=physics.lp_um,
                           temperature_c=physics.temperature_c, diameter_nm=physics.diameter_nm,
                           sigma_length_um=physics.sigma_length_um, sigma_shear_rate_s=flow.sigma_shear_rate_s)
    if position is not None:
        out["channel_y_um"] = position["channel_y_um"].to_numpy(dtype=float)
        out["flow_velocity_um_s"] = position["flow_velocity_um_s"].to_numpy(dtype=float)
    interest = out[out["filament"] == 0]
    known = np.isfinite(interest["shear_rate_s"].to_numpy(dtype=float))
    info["rows_without_shear_rate"] = int(len(out) - np.isfinite(out["shear_rate_s"]).sum())
    info["filament_0"] = {
        name: _nanmedian(interest[name]) for name in
        ("shear_rate_s", "mubar", "mubar_err", "c", "mubar_over_c", "mubar_over_c_err",
         *(("channel_y_um",) if position is not None else ()))}
    info["filament_0"]["frames_with_shear_rate"] = int(known.sum())
    if position is not None:
        # A filament cannot lie closer to a wall than half its length (it would be in the
        # wall): the position (speed, stage offset) is wrong, or the filament is stuck.
        y = info["filament_0"]["channel_y_um"]
        half = 0.5 * _nanmedian(interest.loc[interest["status"] == "ok", "length_um"])
        if math.isfinite(y) and math.isfinite(half) and min(y, flow.width_um - y) < half:
            how = {"velocity": "its speed", "stage": "the stage record and offset", "channel_y": "y_um"}[plan.source]
            found_warnings.append(f"filament 0: placed {min(y, flow.width_um - y):.3g} um from a side wall (from "
                                  f"{how}), closer than half its length ({half:.3g} um): check the position "
                                  "(a stuck filament, a stage that was not logged?)")
    info["warnings"] = found_warnings
    return out, info
