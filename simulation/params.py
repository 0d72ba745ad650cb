"""Parameters of a simulation run, with units, defaults and the automatic time step.

Units (the paper's supporting information): lengths in the contour length
``L``; time in the bending relaxation time ``8 pi mu L^4 / B``; the imposed
flow is ``U0 = mubar A r`` with ``A`` a constant 2x2 matrix (shear:
``A = [[0, 1], [0, 0]]``, so ``U0 = mubar y e_x``); ``mubar = 8 pi mu
gamma_dot L^4 / B`` is then the flow's rate in units of the inverse
relaxation time, and ``strain = mubar t``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from actintrack.deprecation import deprecated_property, renamed_keywords

from .errors import SimulationParameterError

__all__ = [
    "SimulationParams",
    "FLOW_PRESETS",
    "slenderness_from_aspect_ratio",
    "BETA_1",
    "AUTO_DT_FLOW_DETERMINISTIC",
    "AUTO_DT_FLOW_BROWNIAN",
    "AUTO_DT_RELAXATION",
]

#: First root of cos(b) cosh(b) = 1 (free-free beam); mode-1 rate (c + 2) BETA_1**4 for local drag.
BETA_1 = 4.730040744862704

#: Automatic step with a flow and no noise: this fraction of 1 / (mubar ||A||).
#: The deterministic scheme is second order; at this step max E and min L_ee of a
#: buckling run are within 1e-3 of those at half the step (tests/test_simulation_physics.py,
#: ``test_convergence_in_dt_is_second_order``; the 10x-smaller-step comparison without
#: noise is printed by benchmarks/bench_simulation.py).
AUTO_DT_FLOW_DETERMINISTIC = 0.01
#: Automatic step with a flow and noise (first order in the noise; the flow term is
#: taken at the step's midpoint): this fraction of 1 / (mubar ||A||). At a vanishing
#: noise the Brownian scheme then follows SBDF2 at the same step to <= 0.003 L in
#: shape and 0.6 % in max E at mubar/c = 1e2..1e6 (tests/test_brownian_flow.py).
AUTO_DT_FLOW_BROWNIAN = 0.005
#: Upper bound on any automatic step: this fraction of the slowest bending relaxation
#: time 1 / ((c + 2) BETA_1**4), so the first bending mode is resolved even without flow.
AUTO_DT_RELAXATION = 0.05

#: Named flows: U0 = mubar A r. The planar presets have strain rate mubar/2, the
#: strain rate along the extensional/compressional axis of the shear with the same mubar,
#: so a filament along x in 'compression' feels what it feels at the compressional axis
#: of the shear (without the rotation).
FLOW_PRESETS = {
    "shear": ((0.0, 1.0), (0.0, 0.0)),
    "extension": ((0.5, 0.0), (0.0, -0.5)),
    "compression": ((-0.5, 0.0), (0.0, 0.5)),
}

_MOBILITIES = ("nonlocal", "local")
_DEFAULT_DIAMETER_NM = 8.0


def slenderness_from_aspect_ratio(eps: float) -> float:
    """Slenderness ``c = -ln(eps^2 e)`` for the aspect ratio ``eps = d / L``."""
    if not (eps > 0 and math.isfinite(eps)):
        raise SimulationParameterError(f"aspect_ratio must be a positive number, got {eps!r}")
    return -math.log(eps * eps * math.e)


def _fail(message: str):
    raise SimulationParameterError(message)


@dataclass(frozen=True)
class SimulationParams:
    """Everything that defines a run (recorded in ``meta.json``).

    Parameters
    ----------
    mubar : float
        Elasto-viscous number ``8 pi mu gamma_dot L^4 / B`` (dimensionless): the
        flow's rate in inverse relaxation times. 0 means no flow.
    lp_over_l : float
        Persistence length over contour length (dimensionless); ``math.inf``
        switches the Brownian forces off. The noise amplitude is ``sqrt(L / lp)``.
    c : float, optional
        Slenderness ``c = -ln(eps^2 e) > 0`` (dimensionless). Give ``c`` or
        ``aspect_ratio``, not both; with neither, ``c`` follows from
        ``length_um`` and an 8 nm diameter.
    aspect_ratio : float, optional
        ``eps = d / L`` (dimensionless); sets ``c = -ln(eps^2 e)``.
    n_points : int
        Points on the discretised filament (N >= 8); N - 1 segments of length 1/(N-1).
    dt : float, optional
        Time step in relaxation times ``8 pi mu L^4 / B``. None: automatic,
        ``min(f / (mubar ||A||), 0.05 / ((c + 2) beta_1^4))`` with f = 0.01 without
        noise (second-order scheme) and 0.005 with noise (first-order scheme);
        in both cases rounded down so that the output interval is a whole number of steps.
    duration : float, optional
        Length of the run: strain units (``mubar t``) when ``mubar > 0``, else
        relaxation times. None: 20 strain units, or 0.01 relaxation times without flow.
    output_interval : float, optional
        Time between saved frames, in the units of ``duration``. None: duration / 200.
    seed : int
        Seed of the random numbers (numpy ``SeedSequence``), for the noise and the
        random initial perturbation.
    initial_angle_deg : float
        Angle of the initial (mean) tangent from +x, counter-clockwise, degrees.
    perturbation : float
        RMS (radians) of a random perturbation of the initial tangent angle, made of
        the cosine modes n = 1..4 of theta(s) with Gaussian coefficients.
    initial_centerline : array-like (M, 2), optional
        Initial shape; resampled to ``n_points`` points uniform in arclength,
        scaled to unit length and centred. Overrides the angle and perturbation.
    initial_equilibrium : bool
        Draw the initial shape from the thermal equilibrium at ``lp_over_l``
        (mean tangent angle ``initial_angle_deg``); ignored without noise.
    mobility : {'nonlocal', 'local'}
        Slender-body mobility: local anisotropic drag ``Lambda`` plus the
        non-local operator ``K`` (default), or ``Lambda`` only (free draining).
    flow : {'shear', 'extension', 'compression'}
        Named flow matrix ``A`` (see ``FLOW_PRESETS``); ignored when ``flow_matrix`` is given.
    flow_matrix : 2x2 array-like, optional
        General traceless ``A`` in ``U0 = mubar A r``.
    length_um : float
        Contour length in micrometres used to scale output positions (default 10);
        it does not enter the dimensionless dynamics (except through the default ``c``).
    kernel_regularization : float
        Regularisation length ``delta`` of the non-local kernel, in units of L:
        ``1/|R| -> 1/sqrt(|R|^2 + delta^2)`` in both terms of ``K`` (Tornberg and
        Shelley 2004). None: ``delta`` = one segment length. The discrete
        non-local mobility loses positive definiteness at the grid scale when
        ``c`` is small for the resolution (its smallest eigenvalue falls by about
        2.8 per doubling of N); measured positive for c >= 11 up to N = 128 and
        for c = 8 up to N = 32. A run that meets a non-positive mobility stops
        with :class:`SimulationBlowUpError`.
    """

    mubar: float = 0.0
    lp_over_l: float = math.inf
    c: float | None = None
    aspect_ratio: float | None = None
    n_points: int = 64
    dt: float | None = None
    duration: float | None = None
    output_interval: float | None = None
    seed: int = 0
    initial_angle_deg: float = 0.0
    perturbation: float = 0.0
    initial_centerline: tuple | None = None
    initial_equilibrium: bool = False
    mobility: str = "nonlocal"
    flow: str = "shear"
    flow_matrix: tuple | None = None
    length_um: float = 10.0
    kernel_regularization: float | None = None

    def __post_init__(self):
        def number(name, value, *, positive=False, nonneg=False, allow_inf=False):
            try:
                v = float(value)
            except (TypeError, ValueError):
                _fail(f"{name} must be a number, got {value!r}")
            if math.isnan(v) or (math.isinf(v) and not allow_inf):
                _fail(f"{name} must be finite, got {value!r}")
            if positive and not v > 0:
                _fail(f"{name} must be > 0, got {value!r}")
            if nonneg and v < 0:
                _fail(f"{name} must be >= 0, got {value!r}")
            return v

        set_ = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731 (frozen dataclass)
        set_("mubar", number("mubar", self.mubar, nonneg=True))
        set_("lp_over_l", number("lp_over_l", self.lp_over_l, positive=True, allow_inf=True))
        if self.c is not None and self.aspect_ratio is not None:
            _fail("give either c or aspect_ratio, not both")
        if self.c is not None:
            set_("c", number("c", self.c, positive=True))
        if self.aspect_ratio is not None:
            eps = number("aspect_ratio", self.aspect_ratio, positive=True)
            if eps >= math.exp(-0.5):
                _fail(f"aspect_ratio {eps!r} is too large for slender-body theory (c = -ln(eps^2 e) <= 0)")
            set_("aspect_ratio", eps)
        if isinstance(self.n_points, bool) or int(self.n_points) != self.n_points:
            _fail(f"n_points must be a whole number, got {self.n_points!r}")
        set_("n_points", int(self.n_points))
        if self.n_points < 8:
            _fail(f"n_points must be at least 8, got {self.n_points}")
        if self.n_points > 1024:
            _fail(f"n_points must be at most 1024, got {self.n_points}")
        if self.dt is not None:
            set_("dt", number("dt", self.dt, positive=True))
        if self.duration is not None:
            set_("duration", number("duration", self.duration, positive=True))
        if self.output_interval is not None:
            set_("output_interval", number("output_interval", self.output_interval, positive=True))
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            _fail(f"seed must be a non-negative whole number, got {self.seed!r}")
        set_("seed", int(self.seed))
        set_("initial_angle_deg", number("initial_angle_deg", self.initial_angle_deg))
        set_("perturbation", number("perturbation", self.perturbation, nonneg=True))
        set_("length_um", number("length_um", self.length_um, positive=True))
        if self.kernel_regularization is not None:
            set_("kernel_regularization", number("kernel_regularization", self.kernel_regularization, nonneg=True))
        if self.mobility not in _MOBILITIES:
            _fail(f"mobility must be one of {', '.join(_MOBILITIES)}, got {self.mobility!r}")
        if self.flow_matrix is None and self.flow not in FLOW_PRESETS:
            _fail(f"flow must be one of {', '.join(FLOW_PRESETS)}, got {self.flow!r}")
        if self.flow_matrix is not None:
            a = np.asarray(self.flow_matrix, dtype=float)
            if a.shape != (2, 2) or not np.all(np.isfinite(a)):
                _fail(f"flow_matrix must be a finite 2x2 matrix, got shape {a.shape}")
            if abs(a[0, 0] + a[1, 1]) > 1e-12 * max(1.0, np.abs(a).max()):
                _fail("flow_matrix must be traceless (an incompressible linear flow)")
            if not np.any(a):
                _fail("flow_matrix must not be zero (use mubar = 0 for no flow)")
            set_("flow_matrix", tuple(tuple(float(x) for x in row) for row in a))
            set_("flow", "matrix")
        if self.initial_centerline is not None:
            r = np.asarray(self.initial_centerline, dtype=float)
            if r.ndim != 2 or r.shape[1] != 2 or r.shape[0] < 2 or not np.all(np.isfinite(r)):
                _fail(f"initial_centerline must be a finite (M, 2) array with M >= 2, got shape {r.shape}")
            if not np.any(np.hypot(*np.diff(r, axis=0).T) > 0):
                _fail("initial_centerline has zero length")
            set_("initial_centerline", tuple(tuple(float(x) for x in row) for row in r))
        set_("initial_equilibrium", bool(self.initial_equilibrium))
        if self.output_interval is not None and self.output_interval > self.total_duration:
            _fail(f"output_interval {self.output_interval!r} is longer than the duration {self.total_duration!r}")

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_geometry(cls, length_um: float, diameter_nm: float = _DEFAULT_DIAMETER_NM, **kwargs) -> "SimulationParams":
        """Parameters for a filament of length ``length_um`` (um) and diameter ``diameter_nm`` (nm).

        Sets ``aspect_ratio = d / L`` (hence ``c = -ln(eps^2 e)``) and ``length_um``.
        """
        length = float(length_um)
        d = float(diameter_nm)
        if not (length > 0 and math.isfinite(length)):
            _fail(f"length_um must be > 0, got {length_um!r}")
        if not (d > 0 and math.isfinite(d)):
            _fail(f"diameter_nm must be > 0, got {diameter_nm!r}")
        return cls(aspect_ratio=d * 1e-3 / length, length_um=length, **kwargs)

    # ----------------------------------------------------------------- derived values
    @property
    def slenderness(self) -> float:
        """The slenderness ``c`` actually used."""
        if self.c is not None:
            return self.c
        if self.aspect_ratio is not None:
            return slenderness_from_aspect_ratio(self.aspect_ratio)
        return slenderness_from_aspect_ratio(_DEFAULT_DIAMETER_NM * 1e-3 / self.length_um)

    @property
    def kT(self) -> float:
        """Thermal energy in units of B / L: ``L / lp`` (0 without noise)."""
        return 0.0 if math.isinf(self.lp_over_l) else 1.0 / self.lp_over_l

    @property
    def brownian(self) -> bool:
        return self.kT > 0

    @property
    def flow_rate_matrix(self) -> np.ndarray:
        """The matrix ``A`` of ``U0 = mubar A r``."""
        if self.flow_matrix is not None:
            return np.array(self.flow_matrix, dtype=float)
        return np.array(FLOW_PRESETS[self.flow], dtype=float)

    @property
    def flow_rate(self) -> float:
        """``mubar ||A||_2``: the fastest rate of the imposed flow, in inverse relaxation times."""
        return self.mubar * float(np.linalg.norm(self.flow_rate_matrix, 2))

    @property
    def segment_length(self) -> float:
        return 1.0 / (self.n_points - 1)

    @property
    def regularization(self) -> float:
        """Regularisation length ``delta`` of the non-local kernel actually used (units of L)."""
        if self.kernel_regularization is not None:
            return self.kernel_regularization
        return self.segment_length

    @property
    def total_duration(self) -> float:
        """Duration in the user's units (strain if mubar > 0, else relaxation times)."""
        if self.duration is not None:
            return self.duration
        return 20.0 if self.mubar > 0 else 0.01

    @property
    def time_unit(self) -> str:
        return "strain" if self.mubar > 0 else "relaxation_time"

    def to_relaxation_times(self, value: float) -> float:
        """Convert a duration in the user's units to relaxation times."""
        return value / self.mubar if self.mubar > 0 else value

    @property
    def duration_relaxation_times(self) -> float:
        return self.to_relaxation_times(self.total_duration)

    @property
    def output_interval_relaxation_times(self) -> float:
        interval = self.output_interval if self.output_interval is not None else self.total_duration / 200.0
        return self.to_relaxation_times(interval)

    def automatic_dt(self) -> float:
        """The automatic step (relaxation times) before rounding to the output interval."""
        c = self.slenderness
        dt = AUTO_DT_RELAXATION / ((c + 2.0) * BETA_1**4)
        if self.flow_rate > 0:
            fraction = AUTO_DT_FLOW_BROWNIAN if self.brownian else AUTO_DT_FLOW_DETERMINISTIC
            dt = min(dt, fraction / self.flow_rate)
        return dt

    def steps(self) -> tuple[float, int, int]:
        """``(dt, steps_per_output, n_outputs)``: the step actually used and the output grid.

        The step is the requested (or automatic) one, rounded down so that the
        output interval is a whole number of steps; ``n_outputs`` frames are saved
        at times ``k * interval``, k = 0 .. n_outputs - 1 (the start included),
        enough to cover the duration.
        """
        interval = self.output_interval_relaxation_times
        dt_request = self.dt if self.dt is not None else self.automatic_dt()
        if dt_request > interval:
            dt_request = interval
        per_output = max(1, int(math.ceil(interval / dt_request * (1 - 1e-12))))
        n_intervals = max(1, int(math.ceil(self.duration_relaxation_times / interval * (1 - 1e-9))))
        return interval / per_output, per_output, n_intervals + 1

    def to_dict(self) -> dict:
        """All fields plus the derived values, for ``meta.json``."""
        d = dataclasses.asdict(self)
        dt, per_output, n_out = self.steps()
        d["derived"] = {
            "c_used": self.slenderness,
            "kT_over_B_per_L": self.kT,
            "flow_rate_matrix": self.flow_rate_matrix.tolist(),
            "duration_relaxation_times": self.duration_relaxation_times,
            "duration_unit": self.time_unit,
            "dt_used_relaxation_times": dt,
            "dt_used_strain": dt * self.mubar if self.mubar > 0 else None,
            "steps_per_output": per_output,
            "n_outputs": n_out,
            "n_steps": per_output * (n_out - 1),
            "kernel_regularization_used": self.regularization if self.mobility == "nonlocal" else None,
            "time_unit": "8 pi mu L^4 / B",
            "length_unit": "L",
        }
        return d

    #: Deprecated name of ``lp_over_l`` (one spelling: docs/vocabulary.md).
    lp_over_L = deprecated_property("lp_over_l", "lp_over_L")


# Old keyword (and meta.json key) ``lp_over_L``: accepted with a DeprecationWarning.
renamed_keywords(SimulationParams, {"lp_over_L": "lp_over_l"})
