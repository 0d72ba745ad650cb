"""``actintrack theory``: the theoretical thresholds of C buckling, S buckling and U turns."""

from __future__ import annotations

import math

from ..errors import ActintrackError
from ._options import add_flow_physics
from ._options import print_result

NAME = "theory"
HELP = "buckling and U-turn thresholds in mubar/c, and the J shape (R, phi, V_snake) at a given mubar"
DESCRIPTION = (
    "Thresholds from the linear stability of a straight filament at the compressional axis (local "
    "slender-body theory: C and S modes) and from the J-shape model of Liu et al. 2018 (U turns), for the "
    "slenderness c given by --c or by --length-um and --diameter-nm (none: the large-c limits). With "
    "--mu-bar (or --mu-bar-over-c), also the J shape's fold radius, tilt angle and snaking velocity. "
    "When both --c and --length-um are given, c sets the slenderness and L only scales the fold radius."
)
ORDER = 70


def add_arguments(parser) -> None:
    parser.add_argument("--c", type=float, default=None, help="slenderness c = -ln(eps^2 e) (> 2)")
    parser.add_argument("--length-um", type=float, default=None, help="filament length L, um")
    add_flow_physics(parser, flow=False, physics=("diameter_nm",))  # --diameter-nm (Physics' default)
    m = parser.add_mutually_exclusive_group()
    m.add_argument("--mu-bar", type=float, default=None, help="elasto-viscous number for the J-shape solution")
    m.add_argument("--mu-bar-over-c", type=float, default=None, help="mubar/c for the J-shape solution")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")


def _positive(option, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ActintrackError(f"{option} {value}: must be a positive number")
    return value


def run(args) -> int:
    from .. import theory  # scipy is imported only when the command runs
    from ._options import physics_from_args

    args.diameter_nm = physics_from_args(args).diameter_nm  # the record's default when not given

    _positive("--length-um", args.length_um)
    _positive("--diameter-nm", args.diameter_nm)
    _positive("--mu-bar", args.mu_bar)
    _positive("--mu-bar-over-c", args.mu_bar_over_c)
    c = args.c
    if c is not None:
        if not (math.isfinite(c) and c > 2):
            raise ActintrackError(f"--c {c}: local slender-body theory needs c > 2")
    elif args.length_um is not None:
        if args.length_um * 1e3 <= args.diameter_nm * math.exp(1.5):
            raise ActintrackError(f"--length-um {args.length_um}: too short for diameter {args.diameter_nm} nm (c <= 2)")
        c = theory.slenderness_from_aspect(args.length_um, args.diameter_nm)
    large = theory.buckling_thresholds(None)
    here = theory.buckling_thresholds(c) if c is not None else large
    uturn_large = theory.uturn_threshold()
    uturn = theory.uturn_threshold(c) if c is not None else uturn_large
    result = {
        "c": c,
        "length_um": args.length_um,
        "diameter_nm": args.diameter_nm,
        "c_mode_threshold_mubar_over_c": here.c_mode,
        "s_mode_threshold_mubar_over_c": here.s_mode,
        "uturn_threshold_mubar_over_c": uturn.mubar_over_c,
        "c_mode_threshold_mubar_over_c_large_c": large.c_mode,
        "s_mode_threshold_mubar_over_c_large_c": large.s_mode,
        "uturn_threshold_mubar_over_c_large_c": uturn_large.mubar_over_c,
        "uturn_threshold_mubar": uturn.mubar if c is not None else None,
    }
    mubar = args.mu_bar
    if args.mu_bar_over_c is not None:
        if c is None:
            raise ActintrackError("--mu-bar-over-c: needs --c or --length-um")
        mubar = args.mu_bar_over_c * c
    if mubar is not None:
        if c is None:
            raise ActintrackError("--mu-bar: the J shape needs --length-um (or --c)")
        sol = theory.jshape_solution(mubar, c=c)
        fold_um = sol.radius_over_l * args.length_um if args.length_um is not None else float("nan")
        result.update({
            "mu_bar": mubar,
            "mu_bar_over_c": mubar / c,
            "jshape_exists": sol.exists,
            "fold_radius_um": fold_um,
            "fold_radius_over_l": sol.radius_over_l,
            "phi_rad": sol.phi_rad,
            "v_snake_over_shear_rate_r": sol.v_snake_over_shear_rate_r,
            "v_snake_over_shear_rate_l": sol.v_snake_over_shear_rate_l,
        })
    print_result(result, args.json)
    return 0
