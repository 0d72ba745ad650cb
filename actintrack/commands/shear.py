"""``actintrack shear``: flow velocity and local shear rate at a point of the channel."""

from __future__ import annotations

import argparse
import math
import sys

from .. import shear as _shear
from ..errors import ActintrackError
from ..flow import records_from_mapping
from ._options import add_flow_physics, flow_physics_given, print_result

NAME = "shear"
HELP = "velocity and shear rate of the channel flow at a point (and mubar for a filament there)"
DESCRIPTION = (
    "Pressure-driven flow in the rectangular channel (Fourier-series duct solution, converged to 1e-6): "
    "the velocity and du/dy at distance y from the side wall in the plane z above the bottom wall. "
    "With --length-um, also the filament's elasto-viscous number mubar, slenderness c and mubar/c with "
    "their first-order uncertainties. Give --y-um, or --velocity-um-s to place the filament from its speed "
    "(on the side --y-from-velocity names, lower by default)."
)
ORDER = 60


def add_arguments(parser) -> None:
    # The channel (--width-um ... --flow-rate-nl-s, --y-um), the side (--y-from-velocity) and the physics.
    add_flow_physics(parser)
    # A point's speed given by hand: the one option of shear's own (a movie measures it; see docs/vocabulary.md).
    where = parser.add_argument_group("position (instead of --y-um)")
    where.add_argument("--velocity-um-s", type=float,
                       help="speed of the filament's centre of mass: y is found by inverting the profile, on the "
                            "side --y-from-velocity names (lower, the default, or upper)")
    # Deprecated spelling of --y-from-velocity's side (scripts may use it): hidden from the help.
    where.add_argument("--side", choices=("lower", "upper"), default=None, help=argparse.SUPPRESS)
    f = parser.add_argument_group("filament (optional)")
    f.add_argument("--length-um", type=float, default=None, help="contour length L, um: adds mubar, c and mubar/c")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")


#: Flow options that describe a movie, not a point of the channel.
_NOT_HERE = ("shear_rate_s", "stage_csv", "stage_y_offset_um", "image_y_sign")


def _require_positive(option: str, value: float) -> float:
    if value is None or not math.isfinite(value) or value <= 0:
        raise ActintrackError(f"{option} {value}: must be a positive number")
    return value


def run(args) -> int:
    from ._options import FLAGS

    for name in _NOT_HERE:
        if getattr(args, name) is not None:
            raise ActintrackError(f"{FLAGS[name]}: not an option of shear (it describes a movie); give --y-um or "
                                  "--velocity-um-s")
    if args.flow_rate_nl_s is None:
        raise ActintrackError("the argument --flow-rate-nl-s is required (the flow rate Q, nL/s)")
    if args.y_um is not None and args.velocity_um_s is not None:
        raise ActintrackError("argument --velocity-um-s: not allowed with argument --y-um (give one position)")
    if args.y_um is None and args.velocity_um_s is None:
        raise ActintrackError("one of the arguments --y-um --velocity-um-s is required")
    side = args.y_from_velocity
    if args.side is not None:
        if side is not None and side != args.side:
            raise ActintrackError(f"--side {args.side} and --y-from-velocity {side}: give the side once "
                                  "(--y-from-velocity)")
        print("actintrack shear: --side is deprecated; write --y-from-velocity SIDE", file=sys.stderr)
        side = args.side
    if side is not None and args.velocity_um_s is None:
        raise ActintrackError("--y-from-velocity: shear has no movie to measure the speed in; give --velocity-um-s")
    side = side or "lower"
    given = {k: v for k, v in flow_physics_given(args).items() if k != "y_from_velocity"}
    # The point is placed here (y, or the speed), so the flow record is checked with a placeholder y.
    flow, physics = records_from_mapping({**given, "y_um": given.get("y_um", 0.0)})
    flow.validate()
    geometry = flow.geometry()
    width, height, z = flow.width_um, flow.height_um, flow.z_um
    result = {"width_um": width, "height_um": height, "z_um": z, "flow_rate_nl_s": flow.flow_rate_nl_s}
    if args.velocity_um_s is not None:
        v = args.velocity_um_s
        u_max = geometry.max_velocity()
        if not math.isfinite(v) or v < 0 or v > u_max * (1 + 1e-9):
            raise ActintrackError(f"--velocity-um-s {v}: must be between 0 and the profile's maximum "
                                  f"{u_max:.6g} um/s at z = {z:g} um")
        y = float(_shear.y_from_velocity(v, z, width, height, flow.flow_rate_nl_s, side=side))
        result.update({"input_velocity_um_s": v, "side": side})
    else:
        y = flow.y_um
    result["y_um"] = y
    result["velocity_um_s"] = float(geometry.velocity(y))
    result["shear_rate_s"] = float(geometry.shear_rate(y))
    if args.length_um is not None:
        length = _require_positive("--length-um", args.length_um)
        physics.validate()
        numbers = _shear.elasto_viscous_number(length, result["shear_rate_s"], physics.viscosity_pa_s,
                                               physics.lp_um, physics.temperature_c, physics.diameter_nm,
                                               physics.sigma_length_um, flow.sigma_shear_rate_s)
        result.update({"length_um": length, **{k: v for k, v in physics.to_dict().items() if k != "sigma_lp_um"},
                       "sigma_shear_rate_s": flow.sigma_shear_rate_s,
                       "bending_rigidity_pn_um2": _shear.bending_rigidity(physics.lp_um, physics.temperature_c)
                       * _shear.PN_UM2_PER_N_M2})
        result.update(numbers.to_dict())
    print_result(result, args.json)
    return 0
