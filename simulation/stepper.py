"""Time steppers for ``R(q) dq/dt = -A q + f_flow(q) (+ Brownian forces)``.

Deterministic runs (no noise): **SBDF2**, the second-order semi-implicit
backward differentiation formula (as in Tornberg and Shelley 2004): bending
``-A q`` implicit, the resistance ``R`` and the flow force evaluated at the
extrapolated state ``2 q_n - q_{n-1}``::

    (3 R* + 2 dt A) q_{n+1} = R* (4 q_n - q_{n-1}) + 2 dt f_flow*

The first step is backward Euler. Second order in ``dt``; stable with steps far
above the grid's bending time; the flow is explicit, which is what limits
``dt`` to a fraction of ``1 / mubar``.

Brownian runs: a **modified backward Euler** step with a random-finite-
difference (RFD) drift::

    (R_n + dt A) q_{n+1} = R_n q_n + dt f_flow,n + sqrt(2 kT dt) J^T M^{-1/2} W1
                           + dt sqrt(kT) D^T W2 + dt R_n d_n

- ``J^T M^{-1/2} W1`` has covariance ``R_n``; the extra ``dt sqrt(kT) D^T W2``
  (``A = D^T D``) makes the stationary covariance of the linear step exactly
  ``kT A^{-1}`` for *any* ``dt`` (plain backward Euler under-samples a mode of
  rate ``lambda`` by ``1 + lambda dt / 2``): the noise covariance solves
  ``G^{-1} C G^{-T} - C = Q`` for ``C = kT A^{-1}``, ``G = (I + dt N A)^{-1}``,
  giving ``Q = 2 kT dt N + kT dt^2 N A N``.
- ``d_n = kT div N`` (the Ito drift of the shape-dependent mobility
  ``N = R^{-1}``), estimated without bias by the RFD
  ``(kT / eps) [N(q + eps W~) - N(q)] W~`` with a tiny ``eps``: the drift is
  measured at the scale ``eps``, not at the scale of a (large) step, which is
  where a Fixman midpoint fails when ``dt`` is far above the grid time.

- The mobility (and with it ``R``, the flow force and the Brownian force) is
  evaluated on the **deterministic shape** ``S``: the state less the
  noise-driven part of its *unresolved* tangent-angle cosine modes (those
  with ``dt lambda_n > RESOLVED_RATE``, ``lambda_n = (c + 2) ((n + 1/2) pi)^4``;
  none when ``dt`` is below the grid's bending time), taken half a step
  ahead along the previous step's noise-free increment. The step is linear
  in its right-hand side, so the noise-driven part is carried exactly by
  the same step, ``x' = (I - Pi) [P (R x + noise terms) + drift]`` (``Pi``
  the projector onto the resolved modes); what is left of the unresolved
  modes is their deterministic response (a fold in flow, the coupling to
  the resolved modes). Why not the full state: the unresolved modes are
  redrawn from their equilibrium every step, and with the mobility of the
  full shape their jumps changed the mobility within a step, which
  over-sampled the shape fluctuations (N = 32, L/lp = 1,
  ``dt lambda_1 = 1e-4``: <E> +3.8 %, a_1^2 +48 %, a_2^2 +16 %). Why not the
  resolved modes alone (the scheme before, ``mobility_shape="resolved"``):
  that also removed the deterministic part of those modes, smoothing the
  flow force and drag of folds (at a vanishing noise, N = 32, mubar/c = 1e6:
  0.096 L from SBDF2 in shape, min L_ee 0.014 L short). Why half a step
  ahead: the flow force at the start of the step is first order (the weak C
  buckle at mubar/c = 1e3: max E 1.3 % low against SBDF2); along the
  noise-free increment it is at the midpoint, and the mobility still
  depends on the past only through smooth terms. Any positive mobility
  field keeps ``exp(-E / kT)`` the equilibrium of the continuous dynamics;
  the measured bias of the discrete step is in
  ``benchmarks/bench_equilibrium_bias.py``. In the small-noise limit the
  step becomes backward Euler in bending with the flow at the midpoint
  and follows SBDF2 (``tests/test_brownian_flow.py``).

So the stiff grid modes are sampled from their exact conditional equilibrium
whatever ``dt``, and the slow modes get the drift right; equipartition at
the steps actually used is checked in ``tests/test_simulation_equilibrium.py``.
Deterministic runs (SBDF2) use the full shape.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time

import numpy as np

from . import kernels
from .errors import SimulationBlowUpError

__all__ = ["GaussianNoise", "CoarsenedNoise", "Integrator", "RFD_EPSILON"]

#: Size of the random finite difference (angles, radians). Small enough for a
#: negligible O(eps) bias, large enough that rounding (about 1e-16 cond(R) / eps)
#: stays far below the statistical noise of the estimator.
RFD_EPSILON = 1e-6

#: Steps whose random numbers are drawn at once (the random stream is the same whatever
#: the slicing of the compiled calls).
NOISE_CHUNK = 2048

#: Wall time (seconds) of one compiled call: Python handles signals (SIGINT, SIGTERM)
#: only between calls, so a stop request waits at most about this long.
SLICE_SECONDS = 0.2

#: Steps of the first compiled call of an integrator, before its speed is known.
FIRST_SLICE = 4

#: A step that turns any segment by more than this (radians) is a blow-up.
MAX_ANGLE_STEP = 0.5 * math.pi

#: A Brownian step resolves the tangent-angle modes with ``dt lambda_n <= RESOLVED_RATE``
#: (``lambda_n = (c + 2) ((n + 1/2) pi)^4``, free-free beam, local drag); the
#: noise-driven part of the others is left out of the shape on which it evaluates
#: the mobility and the flow force.
RESOLVED_RATE = 0.1

#: Shapes on which a Brownian step can evaluate the mobility and the flow force (module docstring).
MOBILITY_SHAPES = ("deterministic", "resolved", "full")
_SHAPE_CODES = {"deterministic": kernels.SHAPE_DETERMINISTIC, "resolved": kernels.SHAPE_RESOLVED,
                "full": kernels.SHAPE_FULL}


def resolved_projector(n_points: int, c: float, dt: float, rate: float | None):
    """Projector onto the resolved tangent-angle cosine modes, and how many modes it keeps.

    The modes are the discrete cosines ``cos(n pi (j + 1/2) / (N - 1))`` of the
    segment angles (orthogonal on the segments), ``n = 0`` (the mean angle)
    always kept. With ``rate`` None, or when every mode is resolved, the
    projector is the identity and the count is ``N - 1``.
    """
    nseg = n_points - 1
    n = np.arange(nseg)
    if rate is None:
        keep = n
    else:
        keep = n[(n == 0) | (dt * (c + 2.0) * ((n + 0.5) * math.pi) ** 4 <= rate)]
    if len(keep) >= nseg:
        return np.eye(nseg), nseg
    j = np.arange(nseg) + 0.5
    basis = np.cos(np.pi * np.outer(keep, j) / nseg)  # (modes, segments)
    basis /= np.linalg.norm(basis, axis=1, keepdims=True)
    return np.ascontiguousarray(basis.T @ basis), int(len(keep))


_WATCHED_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM") if hasattr(signal, name))


class _StopRequested(BaseException):
    """Raised by :class:`_signals_watched`'s handler to stop a compiled call (or its compile)."""


class _signals_watched:
    """Around one compiled call: a SIGINT or SIGTERM stops it, and reaches the usual handler.

    Python cannot run a handler inside compiled code; one that raises at the
    edge of the call (while numba boxes the results) or while numba compiles
    the kernel comes out of numba as an internal error ("returned a result
    with an exception set", "no compiled object yet"), not as exit 130 / 143.
    So during the call the handler records the signal and stops the call (a
    compile is Python code and may take a minute on busy cores); on the way
    out, whatever numba raised, the recorded signal is delivered again to
    the handler installed before (the command line's), whose exception then
    replaces numba's. Signals are not blocked: a blocked SIGTERM waited for
    the whole compile.
    """

    def __enter__(self):
        import threading

        self.received: list[int] = []
        self.previous = {}
        if threading.current_thread() is not threading.main_thread():
            return self  # only the main thread may install handlers (and receives the signals)
        self.armed = True
        self.previous = {s: signal.getsignal(s) for s in _WATCHED_SIGNALS}
        for s in _WATCHED_SIGNALS:
            signal.signal(s, self._record)
        return self

    def _record(self, signum, frame):
        self.received.append(signum)
        if self.armed:
            raise _StopRequested

    def __exit__(self, exc_type, exc, tb):
        self.armed = False
        for s, handler in self.previous.items():
            signal.signal(s, handler)
        if self.received:
            signal.raise_signal(self.received[0])  # the usual handler raises (KeyboardInterrupt, Terminated)
        return False


class GaussianNoise:
    """Independent standard normal numbers for the Brownian step, from a numpy Generator."""

    def __init__(self, rng: np.random.Generator, n_points: int, rfd_directions: int = 1):
        self.rng = rng
        self.n_points = n_points
        self.sizes = (2 * n_points, n_points - 2, rfd_directions * (n_points - 1))

    def draw(self, n_steps: int):
        """``(W1, W2, Wt)`` for ``n_steps`` steps: node noise, bending noise, RFD direction."""
        total = sum(self.sizes)
        block = self.rng.standard_normal((n_steps, total))
        a, b, _ = self.sizes
        return block[:, :a], block[:, a:a + b], block[:, a + b:]


class CoarsenedNoise:
    """Noise for a run at ``factor`` times the step of a reference run, on the same Brownian path.

    Each coarse increment is the sum of ``factor`` fine ones divided by
    ``sqrt(factor)`` (still standard normal), so both runs see the same
    Wiener path: used to compare trajectories at two steps pathwise.
    """

    def __init__(self, fine: GaussianNoise, factor: int):
        self.fine = fine
        self.factor = int(factor)

    def draw(self, n_steps: int):
        w1, w2, wt = self.fine.draw(n_steps * self.factor)
        scale = 1.0 / math.sqrt(self.factor)
        fold = lambda w: w.reshape(n_steps, self.factor, -1).sum(axis=1) * scale  # noqa: E731
        return fold(w1), fold(w2), fold(wt)


class Integrator:
    """Advance a :class:`simulation.model.DiscreteFilament` in time (compiled loops).

    Parameters
    ----------
    model : DiscreteFilament
    dt : float
        Step in relaxation times.
    kT : float
        ``L / lp``; 0 for deterministic runs (SBDF2), > 0 for Brownian runs.
    noise : GaussianNoise or CoarsenedNoise, optional
        Source of the random numbers (required when ``kT > 0``).
    rfd_epsilon : float
        Size of the random finite difference.
    ito_drift : bool
        Keep True; False drops the Ito drift (only to show that the
        equilibrium tests detect its absence).
    resolved_rate : float or None
        Modes with ``dt lambda_n <=`` this are resolved by a Brownian step
        (module docstring); None: every mode.
    mobility_shape : {'deterministic', 'resolved', 'full'}
        The shape on which a Brownian step evaluates the mobility and the flow
        force: the state less the noise-driven part of its unresolved modes,
        half a step ahead (default; module docstring); the resolved modes only
        (the scheme before, smooths folds in flow); the state itself (biased
        equilibrium at steps above the grid time). Kept for the benchmarks.
    exact_bending_noise : bool
        Keep True; False drops the extra noise ``dt sqrt(kT) D^T W2`` that makes
        the step sample the stiff modes exactly (only to show that the
        large-step equipartition tests detect its absence).
    """

    def __init__(self, model, dt: float, kT: float = 0.0, noise=None, rfd_epsilon: float = RFD_EPSILON,
                 ito_drift: bool = True, resolved_rate: float | None = RESOLVED_RATE,
                 mobility_shape: str = "deterministic", exact_bending_noise: bool = True):
        if mobility_shape not in MOBILITY_SHAPES:
            raise ValueError(f"mobility_shape must be one of {', '.join(MOBILITY_SHAPES)}, got {mobility_shape!r}")
        self.model = model
        self.resolved_rate = resolved_rate
        self.projector, self.resolved_modes = resolved_projector(model.n_points, model.c, dt, resolved_rate)
        self.mobility_shape = mobility_shape
        self.ito_drift = bool(ito_drift)
        self.exact_bending_noise = bool(exact_bending_noise)
        self.dt = float(dt)
        self.kT = float(kT)
        self.noise = noise
        self.rfd_epsilon = float(rfd_epsilon)
        self.scheme = "modified-backward-euler+rfd" if self.kT > 0 else "sbdf2"
        if self.kT > 0 and noise is None:
            raise ValueError("a Brownian integrator needs a noise source")
        self._q_prev = None
        # the noise-driven part of the unresolved modes (mobility_shape 'deterministic');
        # zero at the start: the initial shape counts as deterministic
        self._thermal = np.zeros(model.n_points + 1)
        # the previous step's noise-free increment (mobility_shape 'deterministic'): the
        # shape is taken half a step ahead along it
        self._increment = np.zeros(model.n_points + 1)
        self.steps_taken = 0
        self._seconds_per_step = None  # measured wall time of a step (slices the compiled calls)
        # A Brownian step may legitimately redraw the stiff joint angles from equilibrium
        # (std sqrt(2 h kT) for a change) and turn the filament by rotational diffusion
        # (rotational mobility at most 12 (c + 2) per unit length^3); ten standard
        # deviations of either is never thermal.
        self.joint_limit = max(MAX_ANGLE_STEP, 10.0 * math.sqrt(2.0 * model.h * self.kT))
        self.turn_limit = max(MAX_ANGLE_STEP, 10.0 * math.sqrt(2.0 * self.kT * self.dt * 12.0 * (model.c + 2.0)))

    @property
    def time(self) -> float:
        return self.steps_taken * self.dt

    def reset(self):
        """Forget the previous state (the next deterministic step is backward Euler; the
        next Brownian step counts the whole state as deterministic)."""
        self._q_prev = None
        self._thermal = np.zeros(self.model.n_points + 1)
        self._increment = np.zeros(self.model.n_points + 1)

    def advance(self, q, n_steps: int) -> np.ndarray:
        """Take ``n_steps`` steps from ``q``; raise :class:`SimulationBlowUpError` on failure."""
        m = self.model
        q = np.array(q, dtype=float)
        args = (m.n_points, m.h, m.s, m.weights, m.c, m.delta, m.mobility == "nonlocal", m.mubar,
                np.ascontiguousarray(m.flow_matrix, dtype=float))
        done = 0
        while done < n_steps:
            chunk = min(n_steps - done, NOISE_CHUNK)
            if self.kT > 0:
                # the noise is drawn per chunk (the random stream does not depend on the
                # slicing below); the kernel runs on slices of it short enough in wall time
                # that Python sees a signal (SIGINT, SIGTERM) between them
                w1, w2, wt = (np.ascontiguousarray(w) for w in self.noise.draw(chunk))
                start = 0
                while start < chunk:
                    piece = min(chunk - start, self._slice_steps())
                    tic = time.perf_counter()
                    with _signals_watched():
                        q_new, self._thermal, self._increment, steps, status = kernels.advance_brownian(
                            q, self._thermal, self._increment, piece, self.dt, self.kT,
                            w1[start:start + piece], w2[start:start + piece], wt[start:start + piece],
                            self.rfd_epsilon, 1.0 if self.ito_drift else 0.0,
                            1.0 if self.exact_bending_noise else 0.0, self.joint_limit, self.turn_limit,
                            _SHAPE_CODES[self.mobility_shape], self.projector, *args)
                    self._record_speed(steps, time.perf_counter() - tic)
                    self._q_prev = None  # the Brownian scheme is one-step
                    self.steps_taken += steps
                    q = q_new
                    if status != kernels.STATUS_OK:
                        raise SimulationBlowUpError(self._message(status))
                    start += piece
            else:
                start = 0
                while start < chunk:
                    piece = min(chunk - start, self._slice_steps())
                    have_prev = self._q_prev is not None
                    q_prev = self._q_prev if have_prev else q.copy()
                    tic = time.perf_counter()
                    with _signals_watched():
                        q_new, q_prev, steps, status = kernels.advance_deterministic(
                            q, q_prev, have_prev, piece, self.dt, self.joint_limit, self.turn_limit, *args)
                    self._record_speed(steps, time.perf_counter() - tic)
                    if steps > 0:
                        self._q_prev = q_prev
                    self.steps_taken += steps
                    q = q_new
                    if status != kernels.STATUS_OK:
                        raise SimulationBlowUpError(self._message(status))
                    start += piece
            done += chunk
        return q

    def _slice_steps(self) -> int:
        """Steps per compiled call: about :data:`SLICE_SECONDS` of wall time at the speed seen so far."""
        if self._seconds_per_step is None:
            return FIRST_SLICE  # the first call also compiles (or loads) the kernel
        return int(min(NOISE_CHUNK, max(1, SLICE_SECONDS / self._seconds_per_step)))

    def _record_speed(self, steps: int, seconds: float):
        if steps > 0:
            self._seconds_per_step = seconds / steps

    def _message(self, status: int) -> str:
        where = f"at step {self.steps_taken + 1} (t = {self.time + self.dt:.6g} relaxation times)"
        if status == kernels.STATUS_NOT_SPD:
            if self.model.mobility == "nonlocal":
                return (f"the mobility lost positive definiteness {where}: arms of the filament closer "
                        "than the kernel regularisation, or c too small for this N; use a smaller dt, "
                        "fewer points, a larger kernel_regularization or mobility 'local'")
            return f"a time-step matrix lost positive definiteness {where}; use a smaller dt (now {self.dt:.3g})"
        if status == kernels.STATUS_NON_FINITE:
            return f"non-finite state {where}; use a smaller dt (now {self.dt:.3g})"
        return (f"runaway step {where}: a segment turned by more than the step can resolve; "
                f"use a smaller dt (now {self.dt:.3g})")
