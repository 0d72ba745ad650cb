"""Theory of the two transitions: buckling at the compressional axis and the J-shape model.

Two independent pieces, both in the dimensionless variables of the
simulator (length in ``L``, time in ``tau = 8 pi mu L^4 / B``, flow in
``shear_rate * L``), with ``c = -ln(eps^2 e) > 0``: the linear stability of a
straight filament at the compressional axis (:func:`buckling_thresholds`,
:func:`c_mode_threshold`, :func:`s_mode_threshold`) and the J-shape model of
the U-turn (:func:`jshape_solution`, :func:`uturn_threshold_mubar_over_c`).
It lives in the library (both ``actintrack`` and the simulator use it;
``simulation.theory`` re-exports it). Derivations: docs/theory.md and
docs/jshape_derivation.md.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.optimize

__all__ = [
    "BucklingThresholds",
    "buckling_thresholds",
    "c_mode_threshold",
    "s_mode_threshold",
    "compression_growth_rates",
    "CModeGalerkin",
    "c_mode_galerkin",
    "FlipGain",
    "flip_mode_gain",
    "slenderness_from_aspect",
    "log_2l_over_d",
    "JShapeState",
    "JShapeSolution",
    "UTurnThreshold",
    "jshape_elasticity",
    "jshape_state",
    "jshape_residuals",
    "jshape_arc_profile",
    "jshape_roots",
    "jshape_solution",
    "uturn_threshold",
    "uturn_threshold_mubar_over_c",
    "derive_jshape_model",
]

# ============================================================================ linear stability

#: Chebyshev collocation size: the spectrum is converged to ~1e-7 at 32 (checked at 24-40 in
#: the tests); much larger grids lose digits to the N^8 conditioning of the fourth derivative.
STABILITY_POINTS = 32


def _chebyshev(n: int):
    """Chebyshev differentiation matrix and points x_j = cos(pi j / n) on [-1, 1] (Trefethen)."""
    x = np.cos(np.pi * np.arange(n + 1) / n)
    weights = np.hstack([2.0, np.ones(n - 1), 2.0]) * (-1.0) ** np.arange(n + 1)
    dx = x[:, None] - x[None, :]
    d = np.outer(weights, 1.0 / weights) / (dx + np.eye(n + 1))
    d -= np.diag(d.sum(axis=1))
    return d, x


def _coefficients(c):
    """(a, b) of the module docstring: the finite-c factors of the advective and shift terms."""
    if c is None or np.isinf(c):
        return 1.0, 1.0
    c = abs(float(c))
    if c <= 2.0:
        raise ValueError(f"c = {c}: local slender-body theory needs c > 2 (normal/tangential drag ratio)")
    return (c - 2.0) / (c + 2.0), c / (c + 2.0)


@functools.lru_cache(maxsize=64)
def _stability_operators(c_key, n: int = STABILITY_POINTS):
    """Collocation matrices (A0, A1, s, boundary rows) of ``h_t/(c+2) = (A0 + eta A1) h``."""
    a, b = _coefficients(c_key)
    d, x = _chebyshev(n)
    s = x / 2.0
    d1 = 2.0 * d
    d2 = d1 @ d1
    d3 = d2 @ d1
    d4 = d2 @ d2
    a0 = -d4
    a1 = (-(1.0 / 8.0) * (np.diag(0.25 - s**2) @ d2 - np.diag(2.0 * s) @ d1)
          + a * np.diag(s) @ d1 / 4.0 + b * np.eye(n + 1) / 2.0)
    boundary = [0, 1, n - 1, n]
    a0 = a0.copy()
    a0[0], a0[1], a0[n - 1], a0[n] = d2[0], d3[0], d2[n], d3[n]  # h_ss = h_sss = 0 at both ends
    a1 = a1.copy()
    a1[boundary] = 0.0
    return a0, a1, s, boundary


def _is_even(vector: np.ndarray) -> bool:
    # collocation points are symmetric, x_j = -x_(n-j): reversing a vector is s -> -s
    return np.linalg.norm(vector - vector[::-1]) < np.linalg.norm(vector + vector[::-1])


@dataclasses.dataclass(frozen=True)
class BucklingThresholds:
    """Buckling thresholds of a straight filament at the compressional axis, in ``mubar/c``.

    Attributes
    ----------
    c : float or None
        Slenderness used (``None``: the large-c limit).
    c_mode, s_mode : float
        First even (C) and first odd (S) mode thresholds of ``mubar/c``.
    """

    c: float | None
    c_mode: float
    s_mode: float


@functools.lru_cache(maxsize=256)
def _thresholds_cached(c_key, n: int) -> BucklingThresholds:
    a0, a1, _, _ = _stability_operators(c_key, n)
    values, vectors = scipy.linalg.eig(a0, -a1)
    finite = np.isfinite(values)
    values, vectors = values[finite], vectors[:, finite]
    # real, positive eigenvalues; rigid modes give eta = 0 (kept out by eta > 1)
    keep = (np.abs(values.imag) <= 1e-8 * np.abs(values)) & (values.real > 1.0)
    values, vectors = values[keep].real, vectors[:, keep].real
    even = np.array([_is_even(v) for v in vectors.T], dtype=bool)
    return BucklingThresholds(None if c_key is None else float(c_key),
                              float(np.min(values[even])), float(np.min(values[~even])))


def buckling_thresholds(c: float | None = None, n_points: int = STABILITY_POINTS) -> BucklingThresholds:
    """C and S buckling thresholds (``mubar/c``) for slenderness ``c`` (``None``: large c).

    Cached; a first call takes about 2 ms.
    """
    key = None if c is None or np.isinf(c) else round(abs(float(c)), 12)
    _coefficients(key)
    return _thresholds_cached(key, int(n_points))


def c_mode_threshold(c: float | None = None) -> float:
    """``mubar/c`` above which the C (first even) mode grows; 306.4 for large c."""
    return buckling_thresholds(c).c_mode


def s_mode_threshold(c: float | None = None) -> float:
    """``mubar/c`` above which the S (first odd) mode grows; 1548.8 for large c."""
    return buckling_thresholds(c).s_mode


def compression_growth_rates(mubar_over_c: float, c: float | None = None, n_modes: int = 3,
                             n_points: int = STABILITY_POINTS) -> dict:
    """Growth rates of the shape modes of a straight filament at the compressional axis.

    Returns ``{"even": [...], "odd": [...]}``: the ``n_modes`` largest real parts of
    the eigenvalues of ``A0 + eta A1`` per parity, rigid translation and rotation
    excluded, in units of ``(c + 2)/tau`` (``c/tau`` in the large-c limit).  Even
    modes are C-like, odd modes S-like; a mode is unstable when its rate is positive.
    """
    key = None if c is None or np.isinf(c) else abs(float(c))
    a0, a1, s, boundary = _stability_operators(key, int(n_points))
    mass = np.eye(a0.shape[0])
    mass[boundary] = 0.0
    values, vectors = scipy.linalg.eig(a0 + float(mubar_over_c) * a1, mass)
    finite = np.isfinite(values) & (np.abs(values) < 1e12)
    values, vectors = values[finite], vectors[:, finite]
    rigid_basis = np.column_stack([np.ones_like(s), s])
    out = {"even": [], "odd": []}
    for index in np.argsort(-values.real):
        vector = vectors[:, index]
        vector = (vector * np.conj(vector[np.argmax(np.abs(vector))])).real  # remove the arbitrary phase
        coef, *_ = np.linalg.lstsq(rigid_basis, vector, rcond=None)
        if np.linalg.norm(vector - rigid_basis @ coef) < 1e-6 * np.linalg.norm(vector):
            continue  # translation or rotation
        parity = "even" if _is_even(vector) else "odd"
        if len(out[parity]) < n_modes:
            out[parity].append(float(values[index].real))
    return out


# ============================================================================ linear response through a flip
#
# A nearly straight filament in shear rotates as a rigid rod, d theta / dt = -mubar sin^2 theta
# (theta: axis angle from the flow direction, clockwise from 0 to -pi over a flip), and its shape
# feels the axial strain rate mubar sin(theta) cos(theta): compression (eta > 0 in the operator
# above; at the compressional axis theta = -pi/4 exactly eta = mubar/c) while -pi/2 < theta < 0.
# The even (C) shape modes obey h_t = (c + 2) [A0 + eta(theta) A1] h + thermal noise. Projected on
# the even free-free beam modes phi_n (orthonormal on [-1/2, 1/2], phi_ssss = beta_n^4 phi_n) this
# is da/dt = (c + 2) (-Lambda + eta M) a + sqrt(2 (c + 2) L/lp) xi, whose equilibrium at eta = 0 is
# <a_n^2> = (L/lp) / beta_n^4 (equipartition of the bending energy (1/2) int h_ss^2 ds). The
# covariance follows the Lyapunov equation dC/dt = K C + C K^T + Q along the rotation; its mode-1
# element over the equilibrium value is the squared gain of the C mode, the same for every lp/L.

#: Quadrature points for the Galerkin matrix (the beam modes up to beta ~ 24 are smooth on it).
_GALERKIN_POINTS = 4001


@dataclasses.dataclass(frozen=True)
class CModeGalerkin:
    """The C (even) shape modes of a straight filament on the even free-free beam modes (local drag).

    Attributes
    ----------
    c : float or None
        Slenderness (``None``: the large-c limit).
    betas : ndarray
        Free-free beam wavenumbers of the even modes (4.7300, 10.9956, ...), in 1/L.
    coupling : ndarray
        ``M[n, m] = int phi_n A1[phi_m] ds``: the compressional operator of the stability problem
        (per unit ``eta = mubar/c`` of compression) on these modes. The growth rates of the C modes
        at compression ``eta`` are the eigenvalues of ``-diag(betas^4) + eta M``, in ``(c + 2)/tau``.
    """

    c: float | None
    betas: np.ndarray
    coupling: np.ndarray


@functools.lru_cache(maxsize=32)
def _galerkin_cached(c_key, n_modes: int) -> CModeGalerkin:
    a, b = _coefficients(c_key)
    betas = []
    for k in range(n_modes):
        # even free-free modes: tan(beta/2) + tanh(beta/2) = 0, a root just above (4k + 3) pi / 2
        centre = (4 * k + 3) * math.pi / 2
        betas.append(scipy.optimize.brentq(lambda x: math.tan(x / 2) + math.tanh(x / 2), centre - 0.2,
                                           centre + 0.2, xtol=1e-14))
    betas = np.array(betas)
    s = np.linspace(-0.5, 0.5, _GALERKIN_POINTS)
    # phi = cos(beta s)/cos(beta/2) + cosh(beta s)/cosh(beta/2), its derivatives in closed form
    phi, d1, d2 = [], [], []
    for beta in betas:
        cb, chb = math.cos(beta / 2), math.cosh(beta / 2)
        phi.append(np.cos(beta * s) / cb + np.cosh(beta * s) / chb)
        d1.append(beta * (-np.sin(beta * s) / cb + np.sinh(beta * s) / chb))
        d2.append(beta**2 * (-np.cos(beta * s) / cb + np.cosh(beta * s) / chb))
    phi, d1, d2 = (np.array(x) for x in (phi, d1, d2))
    norm = np.sqrt(scipy.integrate.trapezoid(phi * phi, s, axis=1))[:, None]
    phi, d1, d2 = phi / norm, d1 / norm, d2 / norm
    a1_phi = -(1.0 / 8.0) * ((0.25 - s**2) * d2 - 2.0 * s * d1) + a * s * d1 / 4.0 + b * phi / 2.0
    coupling = scipy.integrate.trapezoid(phi[:, None, :] * a1_phi[None, :, :], s, axis=2)
    return CModeGalerkin(None if c_key is None else float(c_key), betas, coupling)


def c_mode_galerkin(c: float | None = None, n_modes: int = 4) -> CModeGalerkin:
    """The C shape modes on ``n_modes`` even free-free beam modes (:class:`CModeGalerkin`); cached."""
    key = None if c is None or np.isinf(c) else round(abs(float(c)), 12)
    _coefficients(key)
    if n_modes < 1:
        raise ValueError(f"n_modes = {n_modes}: need at least 1")
    return _galerkin_cached(key, int(n_modes))


@dataclasses.dataclass(frozen=True)
class FlipGain:
    """Thermal C-mode fluctuations of a rotating straight filament, relative to equilibrium.

    Attributes
    ----------
    mubar_over_c : float
        Flow strength.
    c : float or None
        Slenderness.
    angle_rad : ndarray
        Axis angle from the flow direction, clockwise from near 0 to near -pi; the filament is
        compressed while it lies in (-pi/2, 0).
    gain : ndarray
        rms of the first C mode over its equilibrium rms, ``sqrt(<a_1^2> / <a_1^2>_eq)``, at each
        angle, for a filament in equilibrium at the first angle (the same for every lp/L).
    """

    mubar_over_c: float
    c: float | None
    angle_rad: np.ndarray
    gain: np.ndarray

    @property
    def peak(self) -> float:
        """The largest gain over the flip."""
        return float(np.max(self.gain))


def flip_mode_gain(mubar_over_c: float, c: float | None = None, *, start_rad: float = -math.radians(2.0),
                   stop_rad: float = -math.pi + math.radians(2.0), n_angles: int = 177,
                   n_modes: int = 4) -> FlipGain:
    """Amplification of thermal C-mode bending by the compressional quadrant of one flip.

    Linear response (local slender-body drag) of the even shape modes of a straight filament that
    rotates with the flow (comment above): the Lyapunov equation of their covariance is integrated
    over the axis angle from ``start_rad`` (equilibrium) to ``stop_rad``. Below the C-buckling
    threshold the gain stays of order 1 (thermal bending, slightly amplified); above it, one
    passage amplifies thermal bending by a finite factor. A flip then buckles with a Gaussian
    amplitude of rms ``gain`` times the thermal one, so some flips stay nearly straight.

    Parameters
    ----------
    mubar_over_c : float
        Flow strength mubar/c (> 0).
    c : float, optional
        Slenderness; ``None`` for the large-c limit.
    start_rad, stop_rad : float
        First and last axis angle (rad), ``0 > start_rad > stop_rad > -pi``.
    n_angles : int
        Angles at which the gain is reported (evenly spaced).
    n_modes : int
        Even beam modes kept.

    Returns
    -------
    FlipGain
    """
    if not mubar_over_c > 0:
        raise ValueError(f"mubar_over_c = {mubar_over_c}: must be positive")
    if not 0 > start_rad > stop_rad > -math.pi:
        raise ValueError(f"angles {start_rad}, {stop_rad}: need 0 > start_rad > stop_rad > -pi")
    g = c_mode_galerkin(c, n_modes)
    # time in tau / (c + 2); the rotation rate mubar = (mubar/c) c in those units (c/(c+2) -> 1 for large c)
    rate = float(mubar_over_c) * (1.0 if g.c is None else g.c / (g.c + 2.0))
    lam = np.diag(g.betas**4)
    var_eq = 1.0 / g.betas**4  # per unit L/lp
    noise = 2.0 * np.eye(n_modes)  # per unit L/lp

    def rhs(theta, y):
        cov = y.reshape(n_modes, n_modes)
        k = -lam - float(mubar_over_c) * math.sin(2.0 * theta) * g.coupling
        dcov = k @ cov + cov @ k.T + noise
        return (dcov / (-rate * math.sin(theta) ** 2)).ravel()  # d/dtheta = (d/dt) / (dtheta/dt)

    angles = np.linspace(start_rad, stop_rad, int(n_angles))
    sol = scipy.integrate.solve_ivp(rhs, (angles[0], angles[-1]), np.diag(var_eq).ravel(), t_eval=angles,
                                    method="Radau", rtol=1e-8, atol=1e-14 * var_eq[0])
    if not sol.success:
        raise ValueError(f"flip_mode_gain: integration failed ({sol.message})")
    return FlipGain(float(mubar_over_c), g.c, sol.t, np.sqrt(sol.y[0] / var_eq[0]))


# ============================================================================ slenderness helpers

def slenderness_from_aspect(length_um: float, diameter_nm: float = 8.0) -> float:
    """``c = -ln(eps^2 e) = 2 ln(L/d) - 1`` (the same definition as actintrack.shear)."""
    return 2.0 * math.log(float(length_um) / (float(diameter_nm) * 1e-3)) - 1.0


def log_2l_over_d(c: float | None = None, length_um: float | None = None, diameter_nm: float = 8.0) -> float:
    """``ln(2L/d)`` of the paper's ``c_par = 2 pi mu / ln(2L/d)``.

    From ``c`` when given (``L/d = exp((c + 1)/2)``, so ``ln(2L/d) = ln 2 + (c + 1)/2``),
    otherwise from the length and diameter.
    """
    if c is not None:
        return math.log(2.0) + (abs(float(c)) + 1.0) / 2.0
    if length_um is None:
        raise ValueError("give c or length_um")
    return math.log(2.0 * float(length_um) / (float(diameter_nm) * 1e-3))


# ============================================================================ J-shape model

LAMBDA = 1.0 / math.sqrt(2.0)
_SINH = math.sinh(LAMBDA * math.pi)
_COSH = math.cosh(LAMBDA * math.pi)
_TANH_HALF = math.tanh(LAMBDA * math.pi / 2.0)


def jshape_elasticity(mubar: float, log_ratio: float) -> float:
    """``eps = B/(c_par shear_rate L^4) = 4 ln(2L/d) / mubar`` (``log_ratio = ln(2L/d)``)."""
    return 4.0 * float(log_ratio) / float(mubar)


@dataclasses.dataclass(frozen=True)
class JShapeState:
    """Every quantity of the J-shape model at given ``(R, phi, eps)`` (lengths in L, speeds in shear_rate L).

    ``v_perp(theta) = C1 cosh(lambda theta) + C2 sinh(lambda theta) + sum_n alpha_n cos(n theta)
    + beta_n sin(n theta)`` on the arc; ``t1_velocity`` (cons1) and ``t1_tension`` (cons2) are the
    arm's tangential velocity from velocity and from tension continuity at O; ``t_end = T(pi)``.
    """

    radius: float
    phi: float
    eps: float
    arm_length: float
    y_c: float
    c1: float
    c2: float
    alpha1: float
    beta1: float
    alpha2: float
    beta2: float
    t1_velocity: float
    t1_tension: float
    t_end: float


def jshape_state(radius, phi, eps, force_sign: float = 1.0) -> JShapeState:
    """Closed-form solution of the J-shape equations at ``(R, phi)`` (see docs/jshape_derivation.md).

    ``force_sign = +1`` is the paper's balance ``c . v_rel = +f^e``; ``-1`` the
    literal physical sign in the printed geometry (B enters only as ``force_sign * eps``).
    Works on numpy arrays (and complex numbers, for complex-step derivatives).
    """
    e = force_sign * eps
    r = radius
    arm = 1.0 - np.pi * r
    sin_p, cos_p = np.sin(phi), np.cos(phi)
    sin_2p, cos_2p = np.sin(2 * phi), np.cos(2 * phi)
    # centre of mass height above O: arm int y ds = l^2 sin(phi)/2, arc R^2 (pi cos(phi) - 2 sin(phi))
    y_c = 0.5 * arm**2 * sin_p + r**2 * (np.pi * cos_p - 2.0 * sin_p)
    a = r * cos_p - y_c  # v_f = a - R cos(theta - phi) (times shear_rate)
    c1 = r * sin_2p / 18.0
    c2 = e / (2.0 * r**3 * _SINH) - c1 * _TANH_HALF
    alpha1, beta1 = a * sin_p, -a * cos_p
    alpha2, beta2 = -5.0 / 9.0 * r * sin_2p, 5.0 / 9.0 * r * cos_2p
    t1_velocity = (-LAMBDA * e / (r**3 * _SINH) + y_c * cos_p - 2.0 / 9.0 * r * cos_2p
                   + LAMBDA * r / 9.0 * sin_2p * _TANH_HALF)
    t1_tension = e / (r**2 * arm) - arm / 4.0 * sin_2p + y_c * cos_p
    t_end = (-2.0 * LAMBDA * (c1 * _SINH + c2 * _COSH) - 2.0 / 9.0 * r * cos_2p + r * (1.0 + cos_2p)
             - y_c * cos_p)
    return JShapeState(r, phi, eps, arm, y_c, c1, c2, alpha1, beta1, alpha2, beta2,
                       t1_velocity, t1_tension, t_end)


def jshape_residuals(radius, phi, eps, force_sign: float = 1.0):
    """The two conditions on ``(R, phi)``: ``(cons1 - cons2, T(pi) - T1/2)``; zero at a J shape."""
    st = jshape_state(radius, phi, eps, force_sign)
    return np.array([st.t1_velocity - st.t1_tension, st.t_end - 0.5 * st.t1_tension])


def jshape_arc_profile(theta, radius, phi, eps, force_sign: float = 1.0) -> dict:
    """Velocities and tension along the arc (``theta`` from O = 0 to B = pi).

    Returns ``v_perp`` (radial, outward), ``tangential`` (``T`` along ``e_theta``),
    ``tension`` (in ``c_par shear_rate L^2``), and the fluid's ``v_perp_f``,
    ``v_par_f`` (such that ``v_rel = filament + fluid terms``, as in the SI).
    """
    st = jshape_state(radius, phi, eps, force_sign)
    th = np.asarray(theta, dtype=float)
    lam = LAMBDA
    v = (st.c1 * np.cosh(lam * th) + st.c2 * np.sinh(lam * th) + st.alpha1 * np.cos(th) + st.beta1 * np.sin(th)
         + st.alpha2 * np.cos(2 * th) + st.beta2 * np.sin(2 * th))
    dv = (lam * st.c1 * np.sinh(lam * th) + lam * st.c2 * np.cosh(lam * th) - st.alpha1 * np.sin(th)
          + st.beta1 * np.cos(th) - 2 * st.alpha2 * np.sin(2 * th) + 2 * st.beta2 * np.cos(2 * th))
    a = radius * np.cos(phi) - st.y_c
    vf = a - radius * np.cos(th - phi)
    v_perp_f = vf * np.sin(th - phi)
    v_par_f = vf * np.cos(th - phi)
    dv_perp_f = a * np.cos(th - phi) - radius * np.cos(2 * (th - phi))
    tangential = -2.0 * (dv + dv_perp_f) - v_par_f
    tension = force_sign * 2.0 * radius * (v + v_perp_f) - st.eps / radius**2
    return {"v_perp": v, "tangential": tangential, "tension": tension, "v_perp_f": v_perp_f, "v_par_f": v_par_f}


def _branch_phi(radius, eps, upper: bool, force_sign: float = 1.0):
    """``phi(R)`` on the curve cons1 = cons2, which reads ``P sin 2phi - Q cos 2phi = eps H``."""
    arm = 1.0 - np.pi * radius
    p = arm / 4.0 + LAMBDA * radius / 9.0 * _TANH_HALF
    q = 2.0 / 9.0 * radius
    h = force_sign * (LAMBDA / (radius**3 * _SINH) + 1.0 / (radius**2 * arm))
    amplitude = np.hypot(p, q)
    ratio = eps * h / amplitude
    with np.errstate(invalid="ignore"):
        shift = np.arcsin(ratio)
    delta = np.arctan2(q, p)
    x = delta + (np.pi - shift if upper else shift)
    phi = (x + np.pi) % (2.0 * np.pi) / 2.0 - np.pi / 2.0  # phi is an axis angle: wrap to (-pi/2, pi/2]
    return np.where(np.abs(ratio) <= 1.0, phi, np.nan)


_R_GRID = np.geomspace(1e-5, (1.0 - 1e-9) / np.pi, 24001)


def _complex_step_jacobian(fun, x, h=1e-20):
    x = np.asarray(x, dtype=float)
    columns = []
    for k in range(x.size):
        step = np.zeros(x.size, dtype=complex)
        step[k] = 1j * h
        columns.append(np.imag(fun(x + step)) / h)
    return np.column_stack(columns)


def _newton(eps, guess, force_sign):
    """Newton-type search (scipy's hybrid Powell with an exact complex-step Jacobian) for (R, phi)."""
    fun = lambda x: jshape_residuals(x[0], x[1], eps, force_sign)  # noqa: E731
    sol = scipy.optimize.root(fun, guess, jac=lambda x: _complex_step_jacobian(fun, x), method="hybr",
                              options={"xtol": 1e-13})
    # hybr may report "not making good progress" once the residual is at round-off: judge by the residual
    radius, phi = float(sol.x[0]), float((sol.x[1] + np.pi / 2) % np.pi - np.pi / 2)
    if not (0.0 < radius < 1.0 / np.pi) or np.max(np.abs(fun(np.array([radius, phi])))) > 1e-9:
        return None
    return radius, phi


def jshape_roots(eps: float, force_sign: float = 1.0) -> list[tuple[float, float]]:
    """Every J-shape solution ``(R/L, phi)`` at ``eps``, sorted by ``phi``.

    The curve cons1 = cons2 is solved for ``phi(R)`` in closed form (two branches);
    sign changes of the energy condition along a fine grid in ``R`` (24 001
    points, geometric from 1e-5 L to L/pi) bracket the solutions, which a Newton
    search then converges (residuals below 1e-9).
    """
    found: list[tuple[float, float]] = []
    for upper in (False, True):
        phi = _branch_phi(_R_GRID, eps, upper, force_sign)
        with np.errstate(invalid="ignore"):
            g = jshape_residuals(_R_GRID, phi, eps, force_sign)[1]
        ok = np.isfinite(g)
        crossings = np.where(ok[:-1] & ok[1:] & (np.sign(g[:-1]) != np.sign(g[1:]))
                             & (np.abs(phi[1:] - phi[:-1]) < 0.5))[0]
        for i in crossings:
            # linear interpolation of the crossing as the Newton start
            w = g[i] / (g[i] - g[i + 1])
            guess = np.array([_R_GRID[i] + w * (_R_GRID[i + 1] - _R_GRID[i]), phi[i] + w * (phi[i + 1] - phi[i])])
            root = _newton(eps, guess, force_sign)
            if root is not None and not any(abs(root[0] - r) < 1e-7 and abs(root[1] - p) < 1e-7 for r, p in found):
                found.append(root)
    return sorted(found, key=lambda rp: rp[1])


@dataclasses.dataclass(frozen=True)
class JShapeSolution:
    """The J shape at one elasto-viscous number (NaN fields when none exists).

    Attributes
    ----------
    exists : bool
    mubar, log_ratio, eps : the inputs (``eps = 4 ln(2L/d)/mubar``).
    radius_over_l, phi_rad : fold radius R/L and tilt angle of the straight arm.
    v_snake_over_shear_rate_l : ``T1/(shear_rate L)``, the arm's tangential speed
        (the snaking velocity) in the frame moving with the fluid at the centre of mass.
    v_snake_over_shear_rate_r : ``T1/(shear_rate R)``.
    residual : max |residual| of the two conditions at the solution.
    """

    exists: bool
    mubar: float
    log_ratio: float
    eps: float
    radius_over_l: float
    phi_rad: float
    v_snake_over_shear_rate_l: float
    v_snake_over_shear_rate_r: float
    residual: float

    def fold_radius_um(self, length_um: float) -> float:
        return self.radius_over_l * float(length_um)


def _pick_jshape(roots):
    """The J-shape branch: the root with 0 < phi < pi/2 of smallest phi.

    At the threshold two roots are born together; the one with the smaller
    tilt continues to large mubar with phi -> 0 (the J that becomes a U turn);
    other roots have the arm nearly across the flow or pointing backwards.
    """
    good = [rp for rp in roots if 0.0 < rp[1] < np.pi / 2]
    return min(good, key=lambda rp: rp[1]) if good else None


def jshape_solution(mubar: float, c: float | None = None, length_um: float | None = None,
                    diameter_nm: float = 8.0, force_sign: float = 1.0) -> JShapeSolution:
    """Solve the J-shape model for ``R`` and ``phi`` at elasto-viscous number ``mubar``.

    ``ln(2L/d)`` comes from ``c`` when given, else from ``length_um`` and
    ``diameter_nm`` (see :func:`log_2l_over_d`).  Returns the J branch
    (:func:`_pick_jshape`); ``exists`` is False below the U-turn threshold.
    """
    log_ratio = log_2l_over_d(c, length_um, diameter_nm)
    if not (float(mubar) > 0):
        raise ValueError(f"mubar must be positive, got {mubar}")
    eps = jshape_elasticity(mubar, log_ratio)
    pick = _pick_jshape(jshape_roots(eps, force_sign))
    if pick is None:
        nan = float("nan")
        return JShapeSolution(False, float(mubar), log_ratio, eps, nan, nan, nan, nan, nan)
    radius, phi = pick
    st = jshape_state(radius, phi, eps, force_sign)
    residual = float(np.max(np.abs(jshape_residuals(radius, phi, eps, force_sign))))
    return JShapeSolution(True, float(mubar), log_ratio, eps, radius, phi, float(st.t1_tension),
                          float(st.t1_tension / radius), residual)


@dataclasses.dataclass(frozen=True)
class UTurnThreshold:
    """Critical elasto-viscous number of the J-shape model (where its solutions are born).

    ``eps_c`` is universal (independent of L/d); ``mubar = 4 ln(2L/d)/eps_c``, and
    ``mubar_over_c`` uses ``c`` (``None``: the large-c limit ``2/eps_c``).
    ``radius_over_l`` and ``phi_rad`` locate the fold (saddle-node) point.
    """

    c: float | None
    log_ratio: float | None
    eps_c: float
    mubar: float
    mubar_over_c: float
    radius_over_l: float
    phi_rad: float


def _has_jshape(eps: float) -> bool:
    """Whether the energy condition changes sign on the cons1 = cons2 curve with 0 < phi < pi/2."""
    for upper in (False, True):
        phi = _branch_phi(_R_GRID, eps, upper)
        with np.errstate(invalid="ignore"):
            g = jshape_residuals(_R_GRID, phi, eps)[1]
        ok = np.isfinite(g) & (phi > 0) & (phi < np.pi / 2)
        if np.any(ok[:-1] & ok[1:] & (np.sign(g[:-1]) != np.sign(g[1:])) & (np.abs(phi[1:] - phi[:-1]) < 0.5)):
            return True
    return False


@functools.lru_cache(maxsize=1)
def _critical_eps() -> tuple[float, float, float]:
    """``(eps_c, R, phi)`` at the saddle-node where the J-shape solutions appear.

    A bisection on existence brackets it (the root scan cannot see two roots closer than the
    grid spacing, so it slightly underestimates eps_c); a Newton solve of
    ``{residuals = 0, det d(residuals)/d(R, phi) = 0}`` for ``(R, phi, eps)`` then gives
    the fold point itself.
    """
    lo, hi = 1e-4, 1e-2  # eps = 1e-4 (mubar ~ 1e6) has a J shape; 1e-2 (mubar ~ 3e3) has none
    if not _has_jshape(lo) or _has_jshape(hi):
        raise RuntimeError("J-shape threshold: bracket lost; the model equations changed")
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if _has_jshape(mid):
            lo = mid
        else:
            hi = mid
        if hi / lo - 1.0 < 1e-4:  # the fold solve below does the rest
            break
    radius, phi = _pick_jshape(jshape_roots(lo))

    def fold(x):
        r, p, e = x
        res = jshape_residuals(r, p, e)
        jac = _complex_step_jacobian(lambda y: jshape_residuals(y[0], y[1], e), np.array([r, p]))
        return np.array([res[0], res[1], np.linalg.det(jac)])

    sol = scipy.optimize.root(fold, np.array([radius, phi, lo]), method="hybr", options={"xtol": 1e-13})
    if abs(sol.x[2] / lo - 1.0) < 1e-3 and np.max(np.abs(fold(sol.x))) < 1e-8:
        return float(sol.x[2]), float(sol.x[0]), float(sol.x[1])
    return lo, radius, phi  # fall back on the bracket (within 1e-4 of the fold in eps)


def uturn_threshold(c: float | None = None, length_um: float | None = None,
                    diameter_nm: float = 8.0) -> UTurnThreshold:
    """The J-shape (U-turn) threshold ``mubar_c2`` and ``mubar_c2/c``.

    With ``c`` (or ``length_um`` and ``diameter_nm``) the threshold at that
    slenderness; with neither, the large-c limit ``mubar_c2/c = 2/eps_c``.
    The first call takes ~0.1 s (then cached).
    """
    eps_c, radius, phi = _critical_eps()
    if c is None and length_um is None:
        return UTurnThreshold(None, None, eps_c, float("inf"), 2.0 / eps_c, radius, phi)
    if c is None:
        c = slenderness_from_aspect(length_um, diameter_nm)
    log_ratio = log_2l_over_d(c)
    mubar = 4.0 * log_ratio / eps_c
    return UTurnThreshold(abs(float(c)), log_ratio, eps_c, mubar, mubar / abs(float(c)), radius, phi)


def uturn_threshold_mubar_over_c(c: float | None = None) -> float:
    """``mubar_c2/c`` of the J-shape model at slenderness ``c`` (``None``: large c)."""
    return uturn_threshold(c).mubar_over_c


# ============================================================================ symbolic derivation

def derive_jshape_model(force_sign: int = 1) -> dict:
    """Derive the J-shape model with sympy, from the geometry up (a few seconds).

    Units: L = 1 (the arm length ``l = 1 - pi R`` is kept as a symbol), shear
    rate 1, ``c_par = 1``, ``c_perp = 2``, ``B -> eps``.  The force balance is
    ``c . v_rel = force_sign * f^e`` with ``f^e = B r_ssss - (sigma r_s)_s``
    (``+1``: the paper's convention).  ``y_c`` is kept as a symbol; its
    geometric value is returned as ``y_c_value``.

    Every step is computed, not typed in: the geometry gives the frames, the
    curvature terms and the fluid velocity components; the balances give the
    tension and the tangential velocity; inextensibility gives the ODE, which is
    solved by a trigonometric ansatz (coefficients solved for) plus the
    homogeneous ``cosh``/``sinh``; the boundary conditions give ``C1, C2``;
    continuity at O gives the two ``T1``; the power ``int r_t . f^e ds`` is
    integrated in closed form (the arc integrand is a total derivative).

    Returns
    -------
    dict
        ``symbols``; ``checks`` (name -> expression that must vanish identically;
        some contain the undetermined functions ``T(theta)``, ``sigma(theta)``,
        ``v(theta)`` and must vanish for any choice of them); ``v_perp_arm``,
        ``tension_arm`` (arm, functions of ``s0``); ``v_par_f``, ``v_perp_f``,
        ``ode_rhs`` (of ``2 v'' - v = ode_rhs``), ``v_perp``, ``C1``, ``C2``,
        ``alpha1``, ``beta1``, ``alpha2``, ``beta2``, ``T_arc``, ``tension_arc``
        (functions of ``theta``), ``T1_velocity`` (cons1), ``T1_tension`` (cons2,
        solved for T1), ``arm_power``, ``arc_power``, ``energy_rate``
        (``int r_t . f^e ds`` with ``T1`` symbolic on the arm), ``energy_condition``
        (``eps T1/(2 R^2) - energy_rate``) and ``y_c_value``.
    """
    import sympy as sp

    th, phi, R, l, eps, y_c, s0 = sp.symbols("theta phi R l epsilon y_c s_0", real=True)
    T1, v_arm = sp.symbols("T1 v_perp_AO", real=True)
    kappa = sp.Integer(force_sign)
    lam = 1 / sp.sqrt(2)
    checks = {}

    def linear(expr, x):
        """Root of an expression linear in x (checked): x = -expr(0) / (d expr / dx)."""
        slope = sp.diff(expr, x)
        if sp.diff(slope, x) != 0:
            raise ValueError(f"not linear in {x}")
        return -expr.subs(x, 0) / sp.trigsimp(slope)  # the slopes are short (sin^2 + cos^2 -> 1)

    def linear_system(equations, unknowns):
        matrix, rhs = sp.linear_eq_to_matrix([sp.expand(e) for e in equations], unknowns)
        solution = matrix.applyfunc(sp.nsimplify).LUsolve(rhs)
        return {u: sp.expand(sp.trigsimp(sp.expand(val))) for u, val in zip(unknowns, solution)}

    # --- geometry: O at the origin, A = l (cos phi, sin phi), s0 from A (0) to O (l)
    r_arm = (l - s0) * sp.Matrix([sp.cos(phi), sp.sin(phi)])
    t = sp.diff(r_arm, s0)                       # (-cos phi, -sin phi)
    n = sp.Matrix([-t[1], t[0]])                 # t turned by +90 deg: (sin phi, -cos phi)
    centre = -R * n
    r_arc = centre + R * sp.Matrix([sp.sin(phi - th), -sp.cos(phi - th)])
    e_theta = sp.diff(r_arc, th) / R             # unit tangent, s = l + R theta
    e_r = (r_arc - centre) / R                   # outward normal of the arc
    checks["arc starts at O"] = r_arc.subs(th, 0)
    checks["tangent continuous at O"] = e_theta.subs(th, 0) - t
    checks["e_r continues n at O"] = e_r.subs(th, 0) - n
    checks["|e_theta| = 1"] = sp.Matrix([e_theta.dot(e_theta) - 1])
    checks["d e_theta/dtheta = -e_r"] = sp.diff(e_theta, th) + e_r
    checks["d e_r/dtheta = e_theta"] = sp.diff(e_r, th) - e_theta
    r_ssss = sp.diff(r_arc, th, 4) / R**4
    checks["r_ssss = e_r / R^3"] = r_ssss - e_r / R**3
    y_arm, y_arc = r_arm[1], r_arc[1]
    y_c_value = sp.integrate(y_arm, (s0, 0, l)) + sp.integrate(sp.expand_trig(y_arc) * R, (th, 0, sp.pi))

    # --- straight arm; the fluid moves at (y - y_c) e_x in the frame of the fluid at C
    u_arm = sp.Matrix([y_arm - y_c, 0])
    v_rel_arm = T1 * t + v_arm * n - u_arm
    # f^e = B r_ssss - (sigma r_s)_s = -sigma_s t on a straight arm: no normal force, v_rel . n = 0
    v_perp_arm = sp.expand(linear(v_rel_arm.dot(n), v_arm))
    v_par_rel_arm = sp.expand(v_rel_arm.dot(t))
    # tangential balance c_par v_par_rel = kappa (-sigma_s), sigma(A) = sigma(s0 = 0) = 0
    dummy = sp.Dummy("s", real=True)
    tension_arm = sp.expand(-sp.integrate(v_par_rel_arm.subs(s0, dummy), (dummy, 0, s0)) / kappa)

    # --- arc: r_t = T e_theta + v e_r; fluid (y - y_c) e_x
    T = sp.Function("T")(th)
    v = sp.Function("v")(th)
    sigma = sp.Function("sigma")(th)
    u_arc = sp.Matrix([y_arc - y_c, 0])
    v_par_f = sp.expand(-u_arc.dot(e_theta))   # v_rel . e_theta = T + v_par_f
    v_perp_f = sp.expand(-u_arc.dot(e_r))      # v_rel . e_r = v + v_perp_f
    r_t_arc = T * e_theta + v * e_r
    # inextensibility: (d r_t / ds) . r_s = 0
    checks["inextensibility is T' + v = 0"] = sp.Matrix([sp.expand(sp.diff(r_t_arc, th).dot(e_theta))
                                                         - (sp.diff(T, th) + v)])
    # f^e = B r_ssss - (sigma r_s)_s on the arc, d/ds = (1/R) d/dtheta
    f_e = eps * r_ssss - sp.diff(sigma * e_theta, th) / R
    f_e_par, f_e_perp = f_e.dot(e_theta), f_e.dot(e_r)
    checks["f^e . e_theta = -sigma'/R"] = sp.Matrix([sp.expand(f_e_par) + sp.diff(sigma, th) / R])
    checks["f^e . e_r = sigma/R + B/R^3"] = sp.Matrix([sp.expand(f_e_perp) - sigma / R - eps / R**3])
    f_e_par, f_e_perp = -sp.diff(sigma, th) / R, sigma / R + eps / R**3
    # balances c . v_rel = kappa f^e: c_perp = 2 (normal) gives sigma, c_par = 1 (tangential) gives T
    sigma_from_normal = linear(2 * (v + v_perp_f) - kappa * f_e_perp, sigma)
    T_from_balance = linear(T + v_par_f - kappa * f_e_par.subs(sigma, sigma_from_normal).doit(), T)
    # inextensibility T' = -v turns that into a second-order ODE for v
    ode_rhs = sp.expand(-2 * sp.diff(v_perp_f, th, 2) - sp.diff(v_par_f, th))
    checks["ODE 2v'' - v = -2 v_perp_f'' - v_par_f'"] = sp.Matrix([
        sp.expand(sp.diff(T_from_balance, th) + v) + (2 * sp.diff(v, th, 2) - v - ode_rhs)])

    # particular solution: the right-hand side lies in span{cos, sin, cos 2, sin 2}(theta) (the
    # constant of v_par_f is differentiated away), so the residual of the ansatz vanishes identically
    # once it vanishes at four points where that basis is independent (checked as an identity below)
    a1, b1, a2, b2, C1, C2 = sp.symbols("alpha1 beta1 alpha2 beta2 C1 C2")
    particular = a1 * sp.cos(th) + b1 * sp.sin(th) + a2 * sp.cos(2 * th) + b2 * sp.sin(2 * th)
    residual = 2 * sp.diff(particular, th, 2) - particular - ode_rhs
    nodes = [0, sp.pi / 2, sp.pi / 4, sp.pi / 3]
    trig = linear_system([residual.subs(th, x0) for x0 in nodes], [a1, b1, a2, b2])
    trig = {k: sp.factor(sp.expand_trig(val)) for k, val in trig.items()}
    checks["particular solution solves the ODE"] = sp.Matrix([residual.subs(trig)])
    homogeneous = C1 * sp.cosh(lam * th) + C2 * sp.sinh(lam * th)
    checks["cosh/sinh solve the homogeneous ODE"] = sp.Matrix([sp.simplify(
        2 * sp.diff(homogeneous, th, 2) - homogeneous)])
    v_general = homogeneous + particular.subs(trig)
    # boundary conditions: v continuous at O (v(0) = v_perp_AO(s0 = l)); tension-free at B (sigma(pi) = 0)
    bc_o = v_general.subs(th, 0) - v_perp_arm.subs(s0, l)
    bc_b = sigma_from_normal.subs(v, v_general).doit().subs(th, sp.pi)
    consts = linear_system([bc_o, bc_b], [C1, C2])
    consts = {k: sp.expand(val) for k, val in consts.items()}
    v_perp = v_general.subs(consts)
    T_arc = T_from_balance.subs(v, v_perp).doit()
    tension_arc = sigma_from_normal.subs(v, v_perp).doit()

    # the arm's tangential velocity two ways: T continuous at O, and sigma continuous at O
    T1_velocity = sp.expand(T_arc.subs(th, 0))
    T1_tension = sp.expand(linear(tension_arm.subs(s0, l) - tension_arc.subs(th, 0), T1))

    # power of the elastic forces, int r_t . f^e ds (tension does no work in the interior)
    arm_power = sp.expand(sp.integrate(T1 * (-sp.diff(tension_arm, s0)), (s0, 0, l)))
    arc_integrand = (T * f_e_par + v * f_e_perp) * R
    # with v = -T' (inextensibility) the arc integrand is a total derivative
    total = -sp.diff(T * sigma, th) - eps / R**2 * sp.diff(T, th)
    checks["arc power is a total derivative"] = sp.Matrix([sp.expand(
        arc_integrand.subs(v, -sp.diff(T, th)) - total)])
    antiderivative = -(T_arc * tension_arc) - eps / R**2 * T_arc
    arc_power = antiderivative.subs(th, sp.pi) - antiderivative.subs(th, 0)
    energy_rate = arm_power + arc_power
    energy_condition = eps * T1 / (2 * R**2) - energy_rate

    return {
        "symbols": {"theta": th, "phi": phi, "R": R, "l": l, "eps": eps, "y_c": y_c, "s0": s0, "T1": T1},
        "checks": checks,
        "v_perp_arm": v_perp_arm,
        "tension_arm": tension_arm,
        "v_par_f": v_par_f,
        "v_perp_f": v_perp_f,
        "ode_rhs": ode_rhs,
        "v_perp": v_perp,
        "C1": consts[C1],
        "C2": consts[C2],
        "alpha1": trig[a1],
        "beta1": trig[b1],
        "alpha2": trig[a2],
        "beta2": trig[b2],
        "T_arc": T_arc,
        "tension_arc": tension_arc,
        "T1_velocity": T1_velocity,
        "T1_tension": T1_tension,
        "arm_power": arm_power,
        "arc_power": arc_power,
        "energy_rate": energy_rate,
        "energy_condition": energy_condition,
        "y_c_value": y_c_value,
    }
