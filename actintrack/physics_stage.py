"""The physics stage of ``process``: from the image stage's tables to strain, mubar and turns.

:func:`physics_stage` takes the frames and centrelines tables of the image
stage (:func:`actintrack.process.image_stage`, or a stored run) with a
:class:`~actintrack.flow.Flow` and a :class:`~actintrack.flow.Physics`, and
returns the frames table with the flow columns (:func:`actintrack.flow.flow_columns`)
and the turns table of filament 0 (:func:`actintrack.turns.classify_turns`)
with each turn's local shear rate and mubar (:func:`turn_flow_columns`),
with what meta.json records of both. Nothing is read or written here: the
caller writes the tables once. ``batch`` reruns only this stage when a
movie's image-stage inputs are unchanged. See docs/process.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from .flow import Flow, FlowPlan, Physics, flow_columns
from .turns import TurnParams

__all__ = ["PhysicsStageResult", "TURN_FLOW_COLUMNS", "physics_stage", "turn_flow_columns", "turns_meta"]

#: Columns :func:`turn_flow_columns` appends to the turns table.
TURN_FLOW_COLUMNS = ("length_um", "lp_over_l", "shear_rate_s", "mubar", "mubar_err", "c", "mubar_over_c",
                     "mubar_over_c_err")


@dataclass
class PhysicsStageResult:
    """What :func:`physics_stage` returns.

    Attributes
    ----------
    frames : DataFrame
        The frames table with the flow columns (when a shear rate is known).
    turns : DataFrame or None
        Turns of filament 0 with :data:`TURN_FLOW_COLUMNS` (None with lengths
        in px: fold radius and V_snake need um).
    meta : dict
        ``flow`` (the source, filament 0's medians, warnings), ``turns`` (the
        classification's parameters) and ``turns_result`` (what was found).
    """

    frames: pd.DataFrame
    turns: pd.DataFrame | None
    meta: dict


def physics_stage(frames: pd.DataFrame, centerlines: pd.DataFrame | None, *, flow: Flow | None = None,
                  physics: Physics | None = None, turns: TurnParams | None = None, length_unit: str = "um",
                  frame_interval_s: float | None = 1.0, plan: FlowPlan | None = None) -> PhysicsStageResult:
    """Flow columns, mubar and turns of the image stage's tables.

    Parameters
    ----------
    frames, centerlines : DataFrame
        The image stage's tables (a stored ``<stem>_frames.csv`` may be
        passed again: its flow columns are recomputed).
    flow : Flow, optional
        Where the shear rate comes from (default: none known).
    physics : Physics, optional
        Viscosity, lp, temperature, diameter (default :class:`Physics`).
    turns : TurnParams, optional
        Thresholds of the turn classification.
    length_unit : {"um", "px"}
        The tables' length unit (no mubar and no turns in px).
    frame_interval_s : float or None
        The movie's frame interval (None: unknown; a stage record or
        ``y_from_velocity`` then raise).
    plan : FlowPlan, optional
        A plan already prepared (its stage record read) for ``flow``.

    Examples
    --------
    A straight filament, three frames half a second apart, in a constant shear rate:

    >>> import numpy as np
    >>> from actintrack import tables
    >>> line = np.column_stack([np.linspace(0.0, 10.0, 30), np.zeros(30)])
    >>> frames = tables.frames_table([tables.frame_row(k, 0, line, time_s=0.5 * k, strain=float("nan"),
    ...                                                lp_um=17.0) for k in range(3)])
    >>> result = physics_stage(frames, None, flow=Flow(shear_rate_s=2.0))
    >>> result.frames["strain"].tolist(), result.meta["flow"]["source"], len(result.turns)
    ([0.0, 1.0, 2.0], 'constant', 0)
    """
    physics = physics or Physics()
    turns = turns or TurnParams()
    if plan is None:
        flow = flow or Flow()
        flow.validate()
        physics.validate()
        plan = FlowPlan.prepare(flow, length_unit, frame_interval_s)
    frames = _without_flow_columns(frames)
    frames, flow_info = flow_columns(frames, plan, physics, length_unit)
    turns_df = None
    if length_unit == "um":
        from .turns import classify_turns

        turns_df = turn_flow_columns(classify_turns(frames, centerlines, turns, filament=0), frames, physics,
                                     plan.flow.sigma_shear_rate_s)
    meta = {"flow": flow_info, **turns_meta(turns_df, turns, length_unit)}
    return PhysicsStageResult(frames=frames, turns=turns_df, meta=meta)


def turn_flow_columns(turns: pd.DataFrame, frames: pd.DataFrame, physics: Physics,
                      sigma_shear_rate_s: float | None = None) -> pd.DataFrame:
    """The turns table with each turn's local shear rate and the numbers that follow from it.

    Parameters
    ----------
    turns : DataFrame
        Turns of filament 0 (:func:`actintrack.turns.classify_turns`).
    frames : DataFrame
        The frames table, with ``shear_rate_s`` when a shear rate is known
        (without it the appended columns but ``length_um`` and ``lp_over_l`` are NaN).
    physics : Physics
        Viscosity, lp, temperature, diameter, sigma of L.
    sigma_shear_rate_s : float, optional
        Relative 1-sigma error of the shear rate (``Flow.sigma_shear_rate_s``).

    Returns
    -------
    DataFrame
        ``turns`` with :data:`TURN_FLOW_COLUMNS`: ``length_um`` (filament 0's
        median length over its ok frames), ``lp_over_l``, ``shear_rate_s`` (the
        median |du/dy| over the turn's frames, 1/s), ``mubar``, ``c`` and
        ``mubar/c`` with their errors.
    """
    import numpy as np

    from .shear import elasto_viscous_number

    interest = frames[frames["filament"] == 0]
    ok = interest[interest["status"] == "ok"]
    lengths = ok["length_um"].to_numpy(float)
    lengths = lengths[np.isfinite(lengths)]
    length_um = float(np.median(lengths)) if lengths.size else float("nan")
    frame_no = interest["frame"].to_numpy()
    rate = (np.abs(interest["shear_rate_s"].to_numpy(float)) if "shear_rate_s" in interest
            else np.full(len(interest), np.nan))
    rates = np.full(len(turns), np.nan)
    for k, (a, b) in enumerate(zip(turns["frame_start"].to_numpy(), turns["frame_end"].to_numpy())):
        inside = rate[(frame_no >= a) & (frame_no <= b)]
        inside = inside[np.isfinite(inside)]
        if inside.size:
            rates[k] = float(np.median(inside))
    numbers = elasto_viscous_number(np.full(len(turns), length_um), rates, physics.viscosity_pa_s, physics.lp_um,
                                    physics.temperature_c, physics.diameter_nm, physics.sigma_length_um,
                                    sigma_shear_rate_s)
    out = turns.copy()
    out["length_um"] = length_um
    out["lp_over_l"] = physics.lp_um / length_um if length_um > 0 else np.nan
    out["shear_rate_s"] = rates
    for name in TURN_FLOW_COLUMNS[3:]:
        out[name] = np.asarray(getattr(numbers, name), dtype=float) * np.ones(len(turns))
    return out


def _without_flow_columns(frames: pd.DataFrame) -> pd.DataFrame:
    """The image stage's columns only (a stored table with flow columns gets them recomputed)."""
    from .shear import FLOW_COLUMNS

    extra = [c for c in (*FLOW_COLUMNS, "channel_y_um", "flow_velocity_um_s") if c in frames.columns and c != "strain"]
    return frames.drop(columns=extra) if extra else frames


def turns_meta(turns_df: pd.DataFrame | None, params: TurnParams, unit: str) -> dict:
    """``turns`` (the classification's parameters) and ``turns_result`` (what was found, or why nothing was)."""
    from .turns import turn_params_dict

    if turns_df is None:
        return {"turns": None, "turns_result": {
            "written": False,
            "reason": "lengths in px (no pixel size): the turn measures (fold radius, V_snake) need um"}}
    complete = turns_df[turns_df["complete"].astype(bool)] if "complete" in turns_df else turns_df
    return {"turns": turn_params_dict(params), "turns_result": {
        "written": True, "filament": 0, "n_turns": int(len(turns_df)), "n_complete": int(len(complete)),
        "regime_counts_complete": {str(k): int(v) for k, v in complete["regime"].value_counts().items()}}}
