"""Persistence length from the thermal shape fluctuations of filaments.

The estimator follows Gittes, Mickey, Nettleton and Howard (J. Cell Biol.
1993) for filaments confined to a plane, with the localisation noise, the
time correlation of the frames and the different lengths of the filaments
handled explicitly.

The method, its assumptions and the output fields: docs/persistence.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import optimize, stats

from . import shape
from .errors import ActintrackError

__all__ = [
    "PersistenceParams",
    "FilamentPersistence",
    "PersistenceResult",
    "estimate_persistence",
    "thermal_mode_variance",
    "noise_floor_variance",
    "end_to_end_msd",
    "lp_from_end_to_end",
    "autocorrelation_times",
    "plot_mode_spectrum",
    "write_persistence_json",
    "RESULT_KEYS",
]

#: Keys of ``<stem>_persistence.json`` fixed by the project's conventions.
RESULT_KEYS = ("lp_um", "lp_ci95_um", "lp_tangent_um", "lp_end_to_end_um", "modes_used",
               "noise_floor", "n_filaments", "n_frames", "n_independent", "warnings")


@dataclass(frozen=True)
class PersistenceParams:
    """Parameters of :func:`estimate_persistence` (recorded in the JSON output).

    Attributes
    ----------
    modes : tuple of int or None
        Modes to use for lp. None: chosen automatically (above the noise
        floor, below the amplitude limit, resolved).
    max_mode : int
        Highest mode computed; all admissible modes up to it enter the
        noise-floor fit.
    min_length_um : float
        Filaments shorter than this (um, median over frames) are left out.
    min_points : int
        Centrelines with fewer points are left out.
    min_half_wavelength_um : float
        A mode is admissible only if its half wavelength ``L / n`` is at
        least this long (um): below it the optical resolution and the
        pipeline's smoothing attenuate the shape, which the floor model does
        not describe. (Centrelines that ``process`` traced in movies at
        0.103 um/px, PSF sigma 1.3 px, keep at least 95 % of the thermal
        variance down to a half wavelength of about 1.4 um, 86 % at 1 um,
        48 % at 0.77 um.) Lower it for centrelines without smoothing, such
        as simulations; the fit also drops modes found attenuated.
    max_mode_rms_rad : float
        A mode whose rms amplitude ``sqrt(<a_n^2>)`` (normalised, rad)
        exceeds this is not used: such filaments bend through loops, which
        tracking drops, so the shapes that remain are biased straight.
    min_signal_fraction : float
        A mode is used only if its fitted thermal variance is at least this
        fraction of its total (thermal + noise) variance.
    coarse_spacing_um : float
        Chord length (um) for contour lengths and tangent correlations. (Chords
        of a worm-like chain are shorter than its contour by about
        ``coarse_spacing / (12 lp)``: 0.2 % at lp = 17 um.)
    max_length_deviation : float
        Frames whose contour length differs from the filament's median by
        more than this fraction are dropped (truncated or merged detections).
    max_turn_per_point_rad : float
        Frames whose tangent turns by more than this between neighbouring
        segments are dropped: the points are too close for their noise and
        the angle cannot be followed (or the centreline is broken).
    center : {"auto", "zero", "mean"}
        Second moments about zero (thermal filaments, the default), about
        each filament's mean shape, or about zero unless the mean shape of a
        filament is significantly non-zero ("auto").
    floor_model : {"white", "ends", "none"}
        The localisation-noise floor: "white" (Gittes et al.: independent
        errors ``eps`` of every point, one parameter), "ends" (the end points'
        error and the interior points' noise density fitted separately, for
        pipelines that localise the ends worse), or "none".
    points_on_curve : bool
        True (images): the points lie on a continuous filament, so the
        thermal variance of mode n carries the chord factor ``sinc^4``, and
        contour lengths are measured on chords (robust to noise). False
        (discrete chains such as simulations, whose segment angles are the
        degrees of freedom): no chord factor, and the polyline's own length.
    align_ends : bool
        Orient every frame of a filament like the previous one (the tracker
        may swap the ends), which the mean-shape test needs.
    confidence : float
        Confidence level of the intervals.
    test_alpha : float
        Family-wise false-alarm rate of the warnings' tests.
    """

    modes: tuple[int, ...] | None = None
    max_mode: int = 20
    min_length_um: float = 2.0
    min_points: int = 8
    min_half_wavelength_um: float = 1.5
    max_mode_rms_rad: float = 1.0
    min_signal_fraction: float = 0.5
    coarse_spacing_um: float = 0.4
    max_length_deviation: float = 0.15
    max_turn_per_point_rad: float = 2.0
    center: str = "auto"
    floor_model: str = "white"
    points_on_curve: bool = True
    align_ends: bool = True
    confidence: float = 0.95
    test_alpha: float = 0.01

    def validate(self) -> None:
        """Raise :class:`ActintrackError` for values no analysis can use."""
        if self.modes is not None:
            if len(self.modes) == 0 or any(int(m) != m or m < 1 for m in self.modes):
                raise ActintrackError(f"modes {self.modes!r}: expected positive whole numbers, e.g. 1:6 or 1,2,3",
                                      parameter="modes")
        if int(self.max_mode) != self.max_mode or self.max_mode < 1:
            raise ActintrackError(f"max_mode {self.max_mode!r}: must be a positive whole number")
        positive = {"min_half_wavelength_um": self.min_half_wavelength_um,
                    "max_mode_rms_rad": self.max_mode_rms_rad,
                    "coarse_spacing_um": self.coarse_spacing_um,
                    "max_length_deviation": self.max_length_deviation,
                    "max_turn_per_point_rad": self.max_turn_per_point_rad}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ActintrackError(f"{name} {value!r}: must be a positive number")
        if not (math.isfinite(self.min_length_um) and self.min_length_um >= 0):
            raise ActintrackError(f"min_length_um {self.min_length_um!r}: must be a number >= 0", parameter="min_length_um")
        if not 0 <= self.min_signal_fraction < 1:
            raise ActintrackError(f"min_signal_fraction {self.min_signal_fraction!r}: must be in [0, 1)")
        if not 0 < self.confidence < 1:
            raise ActintrackError(f"confidence {self.confidence!r}: must be in (0, 1)")
        if not 0 < self.test_alpha < 1:
            raise ActintrackError(f"test_alpha {self.test_alpha!r}: must be in (0, 1)")
        if self.floor_model not in ("white", "ends", "none"):
            raise ActintrackError(f"floor_model {self.floor_model!r}: expected 'white', 'ends' or 'none'")
        if self.center not in ("auto", "zero", "mean"):
            raise ActintrackError(f"center {self.center!r}: expected 'auto', 'zero' or 'mean'")
        if self.min_points < 3:
            raise ActintrackError(f"min_points {self.min_points!r}: must be at least 3")


@dataclass(frozen=True, eq=False)
class FilamentPersistence:
    """Result for one filament.

    Attributes
    ----------
    filament : int
        Filament id of the input.
    length_um : float
        Median contour length over the frames kept (um).
    n_frames : int
        Frames kept.
    n_independent : float
        Effective number of independent frames of its slowest used mode.
    lp_um, lp_se_um : float
        Persistence length and its standard error (um) from this filament's
        used modes (the noise floor is the file's).
    lp_ci95_um : (float, float)
        Confidence interval (level ``params.confidence``) for lp (um).
    lp_tangent_um, lp_end_to_end_um : float
        Cross-checks from this filament alone (um).
    modes_used : tuple of int
        Its modes that entered lp.
    centered : str
        "zero" or "mean": about what the second moments were taken.
    status : str
        "ok", or why no lp could be given.
    warnings : tuple of str
        Problems found with this filament.
    """

    filament: int
    length_um: float
    n_frames: int
    n_independent: float
    lp_um: float
    lp_se_um: float
    lp_ci95_um: tuple
    lp_tangent_um: float
    lp_end_to_end_um: float
    modes_used: tuple
    centered: str
    status: str
    warnings: tuple


@dataclass(frozen=True, eq=False)
class PersistenceResult:
    """Persistence length of all filaments of one input together.

    The first attributes are the keys of ``<stem>_persistence.json`` fixed by
    the conventions (:data:`RESULT_KEYS`); :meth:`to_dict` gives them first.

    Attributes
    ----------
    lp_um : float
        Persistence length from the thermal modes (um); NaN when no mode
        rises above the noise floor.
    lp_ci95_um : (float, float)
        Its confidence interval (um), at ``params.confidence``.
    lp_tangent_um : float
        From the tangent correlation (um).
    lp_end_to_end_um : float
        From the mean square end-to-end distance (um).
    modes_used : tuple of int
        Modes that entered lp (in at least one filament).
    noise_floor : dict
        The fitted floor: ``A_um2`` (end points), ``S_um3`` (interior),
        their equivalent localisation errors, the floor of each used mode at
        the median length, and the model.
    n_filaments, n_frames : int
        Filaments used, and distinct frames they come from (1 for a single
        image of many filaments).
    n_independent : float
        Effective number of independent shapes: the sum over filaments of
        the effective frames of each filament's slowest used mode.
    warnings : tuple of str
        Everything that makes the number doubtful.
    lp_se_um : float
        Standard error of lp (um).
    n_shapes : int
        Centrelines used (filament-frames).
    filaments : tuple of FilamentPersistence
        Per-filament results.
    by_mode : tuple of dict
        lp from each mode alone (all filaments), with its interval.
    modes : DataFrame
        One row per filament and mode: statistics, fit, use.
    tangent_correlation : DataFrame
        Lag (um), mean cosine and weight per filament.
    params : PersistenceParams
        The parameters used.
    """

    lp_um: float
    lp_ci95_um: tuple
    lp_tangent_um: float
    lp_end_to_end_um: float
    modes_used: tuple
    noise_floor: dict
    n_filaments: int
    n_frames: int
    n_independent: float
    warnings: tuple
    lp_se_um: float = float("nan")
    n_shapes: int = 0
    filaments: tuple = ()
    by_mode: tuple = ()
    modes: pd.DataFrame = field(default_factory=pd.DataFrame)
    tangent_correlation: pd.DataFrame = field(default_factory=pd.DataFrame)
    params: PersistenceParams = field(default_factory=PersistenceParams)
    fit: dict = field(default_factory=dict)

    def filament(self, filament_id: int) -> FilamentPersistence:
        """The result of one filament by its id."""
        for item in self.filaments:
            if item.filament == filament_id:
                return item
        raise KeyError(filament_id)

    def to_dict(self) -> dict:
        """JSON-ready dict: the conventions' keys first, then the details."""
        out = {key: getattr(self, key) for key in RESULT_KEYS}
        out["lp_ci95_um"] = list(self.lp_ci95_um)
        out["modes_used"] = list(self.modes_used)
        out["warnings"] = list(self.warnings)
        out["lp_se_um"] = self.lp_se_um
        out["n_shapes"] = self.n_shapes
        out["confidence"] = self.params.confidence
        out["lp_by_mode"] = list(self.by_mode)
        out["filaments"] = [dataclasses.asdict(f) for f in self.filaments]
        columns = [c for c in ("filament", "n", "length_um", "k_per_um", "frames", "n_eff", "mean", "observed",
                               "thermal", "noise", "signal_fraction", "rms_rad", "fitted", "used", "lp_mode_um")
                   if c in self.modes.columns]
        out["mode_table"] = self.modes[columns].to_dict("records") if len(self.modes) else []
        out["fit"] = self.fit
        out["params"] = dataclasses.asdict(self.params)
        from .tables import to_jsonable

        return to_jsonable(out)


# ---------------------------------------------------------------- theory
def thermal_mode_variance(length_um, lp_um, n):
    """Thermal ``<A_n^2> = (L / (n pi))^2 / lp`` of the unnormalised modes (um).

    Divide by ``L`` for the normalised modes of
    :func:`actintrack.shape.tangent_modes`: ``(L / lp) / (n pi)^2``.
    """
    n = np.asarray(n, dtype=float)
    return (np.asarray(length_um, dtype=float) / (n * np.pi)) ** 2 / lp_um


def noise_floor_variance(length_um, n, eps_um, n_points):
    """Gittes et al. (1993) floor of ``<A_n^2>`` (um) for a point error ``eps``.

    ``(4 / L) eps^2 [1 + (N - 1) sin^2(n pi / 2N)]`` for ``N`` points with
    independent errors of rms ``eps`` normal to the filament. (The modes of
    :func:`actintrack.shape.tangent_modes` integrate ``cos`` exactly over
    each segment, which multiplies this by ``sinc^2(n pi / 2(N-1))``.)
    """
    n = np.asarray(n, dtype=float)
    return (4.0 / length_um) * eps_um**2 * (1 + (n_points - 1) * np.sin(n * np.pi / (2 * n_points)) ** 2)


def end_to_end_msd(length_um, lp_um):
    """``<R^2> = 4 lp L - 8 lp^2 (1 - exp(-L / (2 lp)))`` of a 2D worm-like chain (um^2)."""
    length = np.asarray(length_um, dtype=float)
    lp = np.asarray(lp_um, dtype=float)
    t = length / (2 * lp)
    # 8 lp^2 (t - 1 + exp(-t)), written so that it stays accurate for t -> 0.
    return 8 * lp**2 * (t + np.expm1(-t))


def lp_from_end_to_end(lengths_um, msd_um2, weights=None) -> float:
    """Solve ``sum w_f <R^2>_f = sum w_f <R^2>(L_f, lp)`` for lp (um).

    Parameters
    ----------
    lengths_um : array
        Contour length of each filament (um).
    msd_um2 : array
        Measured mean square end-to-end distance of each (um^2).
    weights : array, optional
        Weight of each filament (its number of frames); default equal.

    Returns
    -------
    float
        lp (um); NaN when the data are outside what a worm-like chain can
        give (``<R^2> >= L^2`` or ``<= 0``).
    """
    lengths = np.atleast_1d(np.asarray(lengths_um, dtype=float))
    msd = np.atleast_1d(np.asarray(msd_um2, dtype=float))
    w = np.ones_like(lengths) if weights is None else np.atleast_1d(np.asarray(weights, dtype=float))
    ok = np.isfinite(lengths) & np.isfinite(msd) & (lengths > 0) & (w > 0)
    if not ok.any():
        return float("nan")
    lengths, msd, w = lengths[ok], msd[ok], w[ok]
    target = float(np.sum(w * msd))
    rod = float(np.sum(w * lengths**2))
    if not 0 < target < rod:
        return float("nan")

    # <R^2> rises monotonically with lp from 0 to L^2: bracket in log lp.
    def excess(log_lp):
        return float(np.sum(w * end_to_end_msd(lengths, math.exp(log_lp)))) - target

    lo, hi = math.log(1e-6 * lengths.min()), math.log(1e9 * lengths.max())
    if excess(lo) > 0 or excess(hi) < 0:
        return float("nan")
    return math.exp(optimize.brentq(excess, lo, hi, xtol=1e-12))


# -------------------------------------------------------- time correlation
def _autocorrelation(values: np.ndarray, frames: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation ``rho_k`` for ``k = 0..max_lag`` by frame lag.

    Frames may have gaps: each lag uses the pairs of frames that lie that
    far apart.
    """
    x = values - values.mean()
    var = float(np.mean(x * x))
    if var <= 0 or not np.isfinite(var):
        return np.zeros(max_lag + 1)
    span = int(frames[-1] - frames[0]) + 1
    full = np.zeros(span)
    have = np.zeros(span)
    full[frames - frames[0]] = x
    have[frames - frames[0]] = 1.0
    n = max_lag + 1
    size = 1 << int(math.ceil(math.log2(2 * span)))
    fx = np.fft.rfft(full, size)
    fh = np.fft.rfft(have, size)
    products = np.fft.irfft(fx * np.conj(fx), size)[:n]
    pairs = np.rint(np.fft.irfft(fh * np.conj(fh), size)[:n])
    rho = np.zeros(n)
    good = pairs > 0
    rho[good] = products[good] / pairs[good] / var
    rho[0] = 1.0
    return rho


def autocorrelation_times(values, frames=None, window_factor: float = 5.0) -> tuple[float, float, int]:
    """Integrated autocorrelation times of a series and of its square.

    Parameters
    ----------
    values : array
        A series (one mode amplitude per frame, in time order).
    frames : array of int, optional
        Frame numbers (default ``0..n-1``); gaps are allowed.
    window_factor : float
        Sokal's ``c``: the sum runs to the first lag ``W >= c tau(W)``.

    Returns
    -------
    tau_mean : float
        ``1 + 2 sum_{k<=W} rho_k``: the mean of ``n`` frames has the
        variance of ``n / tau_mean`` independent ones.
    tau_square : float
        ``1 + 2 sum_{k<=W} (rho_k^2 - 1 / (n - k))`` for the mean square of
        a Gaussian series (the ``1 / (n - k)`` removes the bias of
        ``rho_k^2`` estimated from ``n - k`` pairs).
    window : int
        ``W``.

    Both are clipped to ``[1, n]``.
    """
    v = np.asarray(values, dtype=float)
    n = v.size
    if n < 4:
        return 1.0, 1.0, 0
    f = np.arange(n) if frames is None else np.asarray(frames, dtype=int)
    order = np.argsort(f, kind="stable")
    v, f = v[order], f[order]
    max_lag = max(1, min(n // 4, int(f[-1] - f[0])))
    rho = _autocorrelation(v, f, max_lag)
    tau = 1.0
    window = max_lag
    for lag in range(1, max_lag + 1):
        tau = 1.0 + 2.0 * float(rho[1:lag + 1].sum())
        if lag >= window_factor * tau:
            window = lag
            break
    tau_mean = 1.0 + 2.0 * float(rho[1:window + 1].sum())
    lags = np.arange(1, window + 1)
    tau_square = 1.0 + 2.0 * float(np.sum(rho[1:window + 1] ** 2 - 1.0 / np.maximum(n - lags, 1)))
    clip = lambda t: float(min(max(t, 1.0), n))  # noqa: E731
    return clip(tau_mean), clip(tau_square), int(window)


# ------------------------------------------------------------------ input
@dataclass
class _Track:
    filament: int
    frames: list
    curves: list


def _tracks_from_table(df: pd.DataFrame) -> list[_Track]:
    needed = ["frame", "filament", "point", "x_um", "y_um"]
    missing = [c for c in needed if c not in df.columns]
    if missing:
        pixel = [c for c in ("x_px", "y_px") if c in df.columns]
        hint = " (the table is in pixels: give the pixel size to process)" if pixel else ""
        raise ActintrackError(f"centrelines table: missing columns {', '.join(missing)}{hint}")
    df = df[needed].dropna()
    tracks = []
    for filament, group in df.groupby("filament", sort=True):
        frames, curves = [], []
        for frame, g in group.groupby("frame", sort=True):
            g = g.sort_values("point", kind="stable")
            frames.append(int(frame))
            curves.append(g[["x_um", "y_um"]].to_numpy(dtype=float))
        tracks.append(_Track(int(filament), frames, curves))
    return tracks


def _tracks_from_input(centerlines, filament_ids, frames) -> list[_Track]:
    if isinstance(centerlines, pd.DataFrame):
        return _tracks_from_table(centerlines)
    if isinstance(centerlines, Mapping):
        return [_Track(int(k), list(range(len(v))), [np.asarray(c, dtype=float) for c in v])
                for k, v in sorted(centerlines.items())]
    if isinstance(centerlines, (Sequence, np.ndarray)):
        curves = [np.asarray(c, dtype=float) for c in centerlines]
        ids = [0] * len(curves) if filament_ids is None else [int(i) for i in filament_ids]
        if len(ids) != len(curves):
            raise ActintrackError(f"filament_ids: {len(ids)} ids for {len(curves)} centrelines")
        numbers = list(range(len(curves))) if frames is None else [int(f) for f in frames]
        if len(numbers) != len(curves):
            raise ActintrackError(f"frames: {len(numbers)} frame numbers for {len(curves)} centrelines")
        by_id: dict[int, _Track] = {}
        for c, i, fr in zip(curves, ids, numbers):
            by_id.setdefault(i, _Track(i, [], [])).frames.append(fr)
            by_id[i].curves.append(c)
        tracks = []
        for i in sorted(by_id):
            t = by_id[i]
            order = np.argsort(t.frames, kind="stable")
            tracks.append(_Track(i, [t.frames[j] for j in order], [t.curves[j] for j in order]))
        return tracks
    raise ActintrackError(
        f"centerlines: expected a centrelines DataFrame, a dict or a list of (N, 2) arrays, "
        f"got {type(centerlines).__name__}")


# ------------------------------------------------------- one filament's data
@dataclass
class _Measured:
    filament: int
    frames: np.ndarray          # frame numbers kept
    length_um: float            # median coarse-grained contour length
    spacing_um: float           # point spacing of the resampled centrelines
    n_points: int
    amplitudes: np.ndarray      # (F, max_mode) unnormalised A_n (um^1/2)
    end_to_end_sq: np.ndarray   # (F,) um^2
    cos_lag_sum: np.ndarray     # sum over frames of the mean cos at each chord lag
    chord_um: float             # chord length of the tangent correlation
    dropped: dict
    input_points: int           # points per centreline before any coarsening


def _coarse_length(r: np.ndarray, spacing: float) -> float:
    raw = shape.contour_length(r)
    n = max(2, int(round(raw / spacing)) + 1)
    return shape.contour_length(shape.resample(r, n))


def _measure(track: _Track, params: PersistenceParams) -> _Measured | str:
    """Modes, end-to-end distances and tangent correlations of one filament (or why not)."""
    dropped = {"too_few_points": 0, "invalid": 0, "length_outlier": 0, "jagged": 0}
    frames, curves = [], []
    for frame, r in zip(track.frames, track.curves):
        if r.ndim != 2 or r.shape[1] != 2 or r.shape[0] < params.min_points:
            dropped["too_few_points"] += 1
            continue
        try:
            r = shape.as_centerline(r)
        except ValueError:
            dropped["invalid"] += 1
            continue
        frames.append(frame)
        curves.append(r)
    if not curves:
        return "no usable centreline"
    # Images: lengths on chords (robust to point noise). A discrete chain (a
    # simulation) is its own polyline, so its length is exact as it stands;
    # chords would shorten it by about coarse_spacing / (12 lp).
    if params.points_on_curve:
        lengths = np.array([_coarse_length(r, params.coarse_spacing_um) for r in curves])
    else:
        lengths = np.array([shape.contour_length(r) for r in curves])
    median = float(np.median(lengths))
    if median < params.min_length_um:
        return f"shorter than min_length_um ({median:.3g} < {params.min_length_um:g} um)"
    keep = np.abs(lengths / median - 1) <= params.max_length_deviation
    dropped["length_outlier"] = int((~keep).sum())
    frames = [f for f, k in zip(frames, keep) if k]
    curves = [c for c, k in zip(curves, keep) if k]
    lengths = lengths[keep]
    length = float(np.median(lengths))

    # Orient every frame like the previous one (the tracker may swap the ends).
    if params.align_ends:
        for i in range(1, len(curves)):
            r, previous = curves[i], curves[i - 1]
            same = np.hypot(*(r[0] - previous[0])) + np.hypot(*(r[-1] - previous[-1]))
            swapped = np.hypot(*(r[0] - previous[-1])) + np.hypot(*(r[-1] - previous[0]))
            if swapped < same:
                curves[i] = r[::-1]

    # Resample with as many points as the centrelines have, unless the points
    # are so close for their noise that the tangent angle jumps by more than
    # max_turn_per_point_rad between neighbouring segments (it then cannot be
    # unwrapped reliably): halve the points until at most 2 % of frames jump.
    n_points = int(np.median([len(r) for r in curves]))

    def jumps(count):
        flags = []
        for r in curves:
            _, theta = shape.tangent_angles(shape.resample(r, count))
            flags.append(theta.size < 2 or float(np.max(np.abs(np.diff(theta)))) > params.max_turn_per_point_rad)
        return np.asarray(flags)

    input_points = n_points
    jagged = jumps(n_points)
    while jagged.mean() > 0.02 and (n_points - 1) // 2 + 1 >= params.min_points:
        n_points = (n_points - 1) // 2 + 1
        jagged = jumps(n_points)
    dropped["jagged"] = int(jagged.sum())

    n_chords = max(3, int(round(length / params.coarse_spacing_um)))
    amplitudes, r2, cos_sum, kept = [], [], np.zeros(n_chords - 1), []
    for frame, r, bad in zip(frames, curves, jagged):
        if bad:
            continue
        uniform = shape.resample(r, n_points)
        amplitudes.append(shape.tangent_modes(uniform, params.max_mode) * math.sqrt(length))
        r2.append(shape.end_to_end(r) ** 2)
        _, chord_theta = shape.tangent_angles(shape.resample(r, n_chords + 1))
        if chord_theta.size == n_chords:
            cos_sum += [float(np.mean(np.cos(chord_theta[j:] - chord_theta[:-j])))
                        for j in range(1, n_chords)]
        kept.append(frame)
    if not kept:
        return "every centreline was dropped (jagged or length outliers)"
    return _Measured(
        filament=track.filament, frames=np.asarray(kept, dtype=int), length_um=length,
        spacing_um=length / (n_points - 1), n_points=n_points, amplitudes=np.asarray(amplitudes),
        end_to_end_sq=np.asarray(r2), cos_lag_sum=cos_sum, chord_um=length / n_chords, dropped=dropped,
        input_points=input_points)


# --------------------------------------------------------- the mode table
def _design(length, spacing, n, points_on_curve: bool):
    """Columns of the variance model for modes ``n`` of one filament: thermal, end noise, interior noise."""
    k = n * np.pi / length
    h = 0.5 * k * spacing
    sinc = np.sinc(h / np.pi)  # numpy's sinc is sin(pi x) / (pi x)
    thermal = (sinc**4 if points_on_curve else np.ones_like(sinc)) / k**2
    end = sinc**2 * np.cos(h) ** 2 / length
    interior = sinc**2 * (2 * np.sin(h) / spacing) ** 2
    return k, thermal, end, interior


def _mode_rows(m: _Measured, params: PersistenceParams) -> pd.DataFrame:
    n = np.arange(1, params.max_mode + 1)
    k, thermal, end, interior = _design(m.length_um, m.spacing_um, n, params.points_on_curve)
    F = len(m.frames)
    rows = []
    for i, mode in enumerate(n):
        a = m.amplitudes[:, i]
        tau_mean, tau_sq, _ = autocorrelation_times(a, m.frames)
        mean = float(a.mean())
        var = float(a.var(ddof=1)) if F > 1 else float("nan")
        rows.append({
            "filament": m.filament, "n": int(mode), "length_um": m.length_um, "spacing_um": m.spacing_um,
            "k_per_um": float(k[i]), "frames": F, "tau_mean": tau_mean, "tau_square": tau_sq,
            "n_eff": F / tau_sq, "n_eff_mean": F / tau_mean, "mean": mean,
            "mean_square": float(np.mean(a * a)), "variance": var,
            "x_thermal": float(thermal[i]), "x_end": float(end[i]), "x_interior": float(interior[i]),
            "admissible": bool(m.length_um / mode >= params.min_half_wavelength_um
                               and mode <= (m.n_points - 1) / 3),
        })
    return pd.DataFrame(rows)


def _mean_test(rows: pd.DataFrame, alpha: float) -> tuple[pd.Series, pd.Series]:
    """t statistic of each mode's mean against zero, and whether it is significant (Bonferroni)."""
    se = np.sqrt(rows["variance"] / rows["n_eff_mean"])
    t = rows["mean"] / se
    testable = (rows["frames"] >= 5) & (se > 0)
    t = t.where(testable)
    count = max(int(testable.sum()), 1)
    p = 2 * stats.t.sf(np.abs(t.fillna(0)), df=np.maximum(rows["n_eff_mean"] - 1, 1))
    return t, testable & (p < alpha / count)


# ------------------------------------------------------------- the fits
def _gamma_fit(design: np.ndarray, observed: np.ndarray, nu: np.ndarray, offset=None,
               lower=None, iterations: int = 200) -> np.ndarray:
    """Maximum likelihood of ``observed ~ E chi2(nu)/nu`` with ``E = design @ p + offset``.

    Fisher scoring for the gamma likelihood with identity link is weighted
    least squares with weights ``nu / E^2``; each step is a bounded linear
    least-squares problem (``p >= lower``, default ``p >= 0``; ``-inf``
    leaves a parameter free).
    """
    offset = np.zeros_like(observed) if offset is None else offset
    target = observed - offset
    lower = np.zeros(design.shape[1]) if lower is None else np.asarray(lower, dtype=float)
    if design.shape[1] == 1 and lower[0] == 0:
        return np.array([_gamma_fit_scale(design[:, 0], observed, nu, offset, iterations)])
    scale = np.sqrt(np.sum(design**2, axis=0))
    scale[scale == 0] = 1.0
    X = design / scale
    expected = np.maximum(observed, 1e-300)
    tiny = 1e-6 * float(np.median(np.abs(observed))) if observed.size else 1e-300
    p = np.zeros(design.shape[1])
    for _ in range(iterations):
        w = np.sqrt(nu) / expected
        q = optimize.lsq_linear(X * w[:, None], target * w, bounds=(lower * 1.0, np.inf),
                                method="bvls", tol=1e-12).x
        new = np.maximum(X @ q + offset, max(tiny, 1e-300))
        done = np.allclose(q, p, rtol=1e-9, atol=1e-12 * max(float(np.max(np.abs(q))), 1e-300))
        p, expected = q, new
        if done:
            break
    return p / scale


def _gamma_fit_scale(t: np.ndarray, observed: np.ndarray, nu: np.ndarray, offset: np.ndarray,
                     iterations: int) -> float:
    """One-parameter case of :func:`_gamma_fit`, ``E = x t + offset``, ``x >= 0`` (scalar scoring)."""
    target = observed - offset
    tiny = 1e-12 * max(float(np.median(np.abs(observed))), 1e-300)
    expected = np.maximum(observed, tiny)
    x = 0.0
    for _ in range(iterations):
        w = nu / expected**2
        new = max(float(np.sum(w * t * target) / np.sum(w * t * t)), 0.0)
        expected = np.maximum(new * t + offset, tiny)
        if abs(new - x) <= 1e-12 * max(abs(new), 1e-300):
            x = new
            break
        x = new
    return x


def _fisher(design: np.ndarray, expected: np.ndarray, nu: np.ndarray) -> np.ndarray:
    w = nu / (2 * expected**2)
    return (design * w[:, None]).T @ design


def _inverse(info: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(info)


#: Parameters of each floor model (besides x = 1/lp).
FLOOR_MODELS = {"white": ("eps2_um2",), "ends": ("A_um2", "S_um3"), "none": ()}


def _floor_columns(rows: pd.DataFrame, model: str) -> np.ndarray:
    """Design columns of the noise floor for ``rows`` (one per floor parameter)."""
    if model == "white":
        # Independent errors eps of every point: A = 4 eps^2 and S = eps^2 ds.
        return (4 * rows["x_end"] + rows["spacing_um"] * rows["x_interior"]).to_numpy()[:, None]
    if model == "ends":
        return rows[["x_end", "x_interior"]].to_numpy()
    return np.zeros((len(rows), 0))


def _dispersion(observed, expected, nu, n_params) -> tuple[float, float, int]:
    """Pearson dispersion of a gamma fit, its p value and degrees of freedom."""
    dof = len(observed) - n_params
    if dof <= 0:
        return float("nan"), float("nan"), dof
    pearson = float(np.sum(nu / 2 * (observed - expected) ** 2 / expected**2))
    return pearson / dof, float(stats.chi2.sf(pearson, dof)), dof


def _joint_fit(rows: pd.DataFrame, model: str) -> dict:
    """x = 1/lp and the floor together, by maximum likelihood over ``rows``.

    lp >= 0; the floor parameters are left free in sign so that their
    estimates are unbiased when the floor is small (a bound at zero would
    bias the floor up, and lp with it); a negative floor also absorbs, to
    first order, the attenuation of the highest modes by blur.
    """
    Z = _floor_columns(rows, model)
    design = np.column_stack([rows["x_thermal"].to_numpy(), Z])
    observed = rows["observed"].to_numpy()
    nu = rows["nu"].to_numpy()
    lower = [0.0] + [-np.inf] * Z.shape[1]
    p = _gamma_fit(design, observed, nu, lower=lower)
    expected = np.maximum(design @ p, 1e-12 * float(np.median(observed)))
    info = _fisher(design, expected, nu)
    cov = np.zeros_like(info)
    free = list(range(design.shape[1])) if p[0] > 0 else list(range(1, design.shape[1]))
    if free:
        cov[np.ix_(free, free)] = _inverse(info[np.ix_(free, free)])
    dispersion, p_value, dof = _dispersion(observed, expected, nu, design.shape[1])
    loglik = float(np.sum(nu / 2 * (-np.log(expected) - observed / expected)))
    return {"model": model, "x": float(p[0]), "theta": p[1:], "cov": cov, "cov_floor": cov[1:, 1:],
            "loglik": loglik,
            "n_rows": int(len(rows)), "dispersion": dispersion, "dispersion_p": p_value, "dof": dof,
            "median_nu": float(np.median(nu)) if len(nu) else float("nan")}


def _no_floor(model: str, n_rows: int) -> dict:
    k = len(FLOOR_MODELS[model])
    return {"model": model, "x": float("nan"), "theta": np.zeros(k), "cov": np.zeros((k + 1, k + 1)),
            "cov_floor": np.zeros((k, k)), "n_rows": n_rows, "dispersion": float("nan"),
            "dispersion_p": float("nan"), "dof": 0, "median_nu": float("nan")}


def _floor_noise(rows: pd.DataFrame, floor: dict) -> np.ndarray:
    return _floor_columns(rows, floor["model"]) @ floor["theta"] if len(rows) else np.zeros(0)


def _interval(x: float, var: float, confidence: float) -> dict:
    """lp = 1/x, its standard error and interval, with x ~ x_true chi2(nu_s)/nu_s, nu_s = 2 x^2 / var."""
    nan = float("nan")
    if not (np.isfinite(x) and x > 0 and np.isfinite(var) and var > 0):
        return {"lp_um": nan, "lp_se_um": nan, "lp_ci": (nan, nan), "nu": nan}
    nu_s = 2 * x * x / var
    alpha = 1 - confidence
    lp = 1 / x
    ci = (lp * stats.chi2.ppf(alpha / 2, nu_s) / nu_s, lp * stats.chi2.ppf(1 - alpha / 2, nu_s) / nu_s)
    return {"lp_um": lp, "lp_se_um": lp * math.sqrt(var) / x, "lp_ci": ci, "nu": nu_s}


def _widen(var: float, fit: dict) -> tuple[float, bool]:
    """Quasi-likelihood: scale the variance by the dispersion when the scatter is significantly too large.

    The Pearson statistic is chi-square-like only when every nu is large, so
    the test is made only then.
    """
    if (fit.get("dof", 0) >= 2 and fit.get("median_nu", 0) >= 10 and fit["dispersion"] > 1
            and fit["dispersion_p"] < 0.05):
        return var * fit["dispersion"], True
    return var, False


def _overall_from_joint(joint: dict, confidence: float) -> dict:
    var, inflated = _widen(float(joint["cov"][0, 0]), joint)
    out = _interval(joint["x"], var, confidence)
    out.update(x=joint["x"], x_var=var, dispersion=joint["dispersion"], inflated=inflated)
    return out


def _fit_lp_fixed_floor(rows: pd.DataFrame, floor: dict, confidence: float, dispersion_test: bool = True) -> dict:
    """x = 1/lp from ``rows`` with the floor fixed at its fit; its variance includes the floor's."""
    nan = float("nan")
    empty = {"lp_um": nan, "lp_se_um": nan, "lp_ci": (nan, nan), "x": nan, "x_var": nan,
             "nu": nan, "dispersion": nan, "inflated": False}
    if rows.empty:
        return empty
    T = rows["x_thermal"].to_numpy()
    Z = _floor_columns(rows, floor["model"])
    noise = Z @ floor["theta"]
    M = rows["observed"].to_numpy()
    nu = rows["nu"].to_numpy()
    x = float(_gamma_fit(T[:, None], M, nu, offset=noise)[0])
    if not x > 0:
        return dict(empty, x=x)
    E = np.maximum(x * T + noise, 1e-12 * float(np.median(M)))
    w = nu / (2 * E**2)
    info_xx = float(np.sum(w * T * T))
    var = 1.0 / info_xx
    if Z.shape[1]:
        # The floor was fitted: propagate its covariance (delta method through the score equation).
        gradient = -(w * T) @ Z / info_xx
        var += float(gradient @ floor["cov_floor"] @ gradient)
    dispersion, p_value, dof = _dispersion(M, E, nu, 1)
    fit = {"dispersion": dispersion, "dispersion_p": p_value, "dof": dof, "median_nu": float(np.median(nu))}
    inflated = False
    if dispersion_test:
        var, inflated = _widen(var, fit)
    out = _interval(x, var, confidence)
    out.update(x=x, x_var=var, dispersion=dispersion, inflated=inflated)
    return out


def _lp_tangent(measured: list[_Measured]) -> tuple[float, pd.DataFrame]:
    """lp from ``<cos(dtheta)> = C0 exp(-d / (2 lp))`` over lags 2..L/2 of all filaments."""
    pieces = []
    for m in measured:
        F = len(m.frames)
        n_lags = m.cos_lag_sum.size
        lag = np.arange(1, n_lags + 1)
        d = lag * m.chord_um
        mean_cos = m.cos_lag_sum / F
        weight = F * (n_lags + 1 - lag) / (n_lags + 1)
        pieces.append(pd.DataFrame({"filament": m.filament, "lag": lag, "lag_um": d,
                                    "mean_cos": mean_cos, "weight": weight}))
    table = pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame(
        columns=["filament", "lag", "lag_um", "mean_cos", "weight"])
    lengths = {m.filament: m.length_um for m in measured}
    use = table[(table["lag"] >= 2) & (table["mean_cos"] > 0.05)
                & (table["lag_um"] <= table["filament"].map(lengths) / 2)]
    if len(use) < 2 or use["lag_um"].nunique() < 2:
        return float("nan"), table
    slope, _ = np.polyfit(use["lag_um"], np.log(use["mean_cos"]), 1, w=np.sqrt(use["weight"]))
    return (float(-1 / (2 * slope)) if slope < 0 else float("nan")), table


# ------------------------------------------------------------- the estimator
def estimate_persistence(centerlines, *, params: PersistenceParams | None = None, filament_ids=None,
                         frames=None, **overrides) -> PersistenceResult:
    """Persistence length, with its interval, from centrelines of thermal filaments.

    Parameters
    ----------
    centerlines : DataFrame, dict or list of (N, 2) arrays
        A centrelines table (columns ``frame, filament, point, x_um, y_um``;
        ``s_um`` is recomputed), a dict ``{filament: [arrays in time
        order]}``, or a list of ``(N, 2)`` arrays in um. A list is one
        filament in time order unless ``filament_ids`` says which filament
        each array belongs to (give every array its own id for a stack of
        independent snapshots of different filaments).
    params : PersistenceParams, optional
        All parameters; keyword ``overrides`` are applied on top.
    filament_ids, frames : sequences of int, optional
        For a list input: the filament and frame number of each array.

    Returns
    -------
    PersistenceResult

    Raises
    ------
    ActintrackError
        Input that holds no usable centreline, or bad parameters.
    """
    params = dataclasses.replace(params or PersistenceParams(), **overrides)
    if params.modes is not None:
        params = dataclasses.replace(params, modes=tuple(int(m) for m in params.modes))
        if max(params.modes) > params.max_mode:
            params = dataclasses.replace(params, max_mode=max(params.modes))
    params.validate()
    tracks = _tracks_from_input(centerlines, filament_ids, frames)
    warnings: list[str] = []
    measured, skipped = [], {}
    for track in tracks:
        m = _measure(track, params)
        if isinstance(m, str):
            skipped[track.filament] = m
        else:
            measured.append(m)
    if not measured:
        reasons = "; ".join(f"filament {k}: {v}" for k, v in list(skipped.items())[:3])
        # a reason may name min_length_um: the command line shows it as its flag
        raise ActintrackError(f"no usable filament in the centrelines ({reasons or 'empty input'})",
                              parameter="min_length_um")
    if skipped:
        warnings.append(f"{len(skipped)} filament(s) left out: "
                        + "; ".join(f"{k}: {v}" for k, v in list(skipped.items())[:5])
                        + (" ..." if len(skipped) > 5 else ""))
    dropped = {}
    for m in measured:
        for key, count in m.dropped.items():
            dropped[key] = dropped.get(key, 0) + count
    total_in = sum(len(t.frames) for t in tracks if t.filament not in skipped)
    if sum(dropped.values()):
        text = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in dropped.items() if v)
        warnings.append(f"{sum(dropped.values())} of {total_in} centrelines dropped ({text})")

    coarsened = [m for m in measured if m.n_points < m.input_points]
    if coarsened:
        m = coarsened[0]
        warnings.append(f"{len(coarsened)} filament(s) have centrelines too jagged for their point spacing "
                        f"(tangent jumps > {params.max_turn_per_point_rad:g} rad between neighbours) and were "
                        f"resampled more coarsely (e.g. filament {m.filament}: {m.input_points} -> {m.n_points} "
                        "points); the noise-floor model is then only approximate")

    rows = pd.concat([_mode_rows(m, params) for m in measured], ignore_index=True)

    # Mean shape: a thermal filament has <A_n> = 0.
    t_stat, significant = _mean_test(rows, params.test_alpha)
    rows["mean_t"] = t_stat
    rows["mean_significant"] = significant
    centered = {}
    for m in measured:
        own = rows["filament"] == m.filament
        bent = bool(rows.loc[own & rows["admissible"], "mean_significant"].any())
        centered[m.filament] = ("mean" if params.center == "mean" or (params.center == "auto" and bent)
                                else "zero")
        if bent:
            worst = rows[own & rows["admissible"]].sort_values("mean_t", key=np.abs, ascending=False).iloc[0]
            warnings.append(
                f"filament {m.filament}: its mean shape is not straight (mode {int(worst['n'])}: "
                f"t = {worst['mean_t']:.1f}); bent by flow or intrinsically curved, not purely thermal"
                + ("; its fluctuations about the mean shape were used" if centered[m.filament] == "mean" else ""))
    about_mean = rows["filament"].map(centered) == "mean"
    # Variance about a mean estimated from correlated frames is low by a factor (1 - tau/F).
    corrected = rows["variance"] * rows["frames"] / np.maximum(rows["frames"] - rows["tau_mean"], 1)
    rows["observed"] = np.where(about_mean, corrected, rows["mean_square"])
    rows["nu"] = np.maximum(np.where(about_mean, rows["n_eff"] - 1, rows["n_eff"]), 1.0)
    rows["centered"] = np.where(about_mean, "mean", "zero")

    rows["rms_rad"] = np.sqrt(rows["observed"] / rows["length_um"])
    amplitude_ok = rows["rms_rad"] <= params.max_mode_rms_rad
    large = rows[rows["admissible"] & ~amplitude_ok]
    if len(large) and params.modes is None:
        warnings.append(f"mode(s) {sorted(set(large['n'].astype(int)))} of {large['filament'].nunique()} "
                        f"filament(s) exceed {params.max_mode_rms_rad:g} rad rms and were not used "
                        "(strongly bent filaments loop and are dropped by tracking)")

    # lp and the noise floor, fitted jointly to every admissible mode of every
    # filament: the modes below the floor fix the floor and carry almost no
    # weight for lp (their thermal part is small against their variance).
    fit_rows = rows["admissible"] & (amplitude_ok if params.modes is None else True)
    n_floor = len(FLOOR_MODELS[params.floor_model])
    if int(fit_rows.sum()) >= n_floor + 4:
        joint = _joint_fit(rows[fit_rows], params.floor_model)
    else:
        joint = _no_floor(params.floor_model, int(fit_rows.sum()))
        if n_floor:
            warnings.append(f"only {int(fit_rows.sum())} admissible modes: too few to fit the noise floor, "
                            "assumed zero (the noise then passes for thermal bending: lp is biased low)")
    # A floor fitted significantly below zero means the highest modes are
    # smaller than thermal: the centreline is smoothed there (optics, the
    # pipeline's fit), which no floor describes. Leave out the top of the
    # wavenumber range until the floor is no longer negative.
    rows["attenuated"] = False
    k_cut = None
    floor_test = {}
    while n_floor and np.isfinite(joint["x"]):
        floor_se = np.sqrt(np.clip(np.diag(joint["cov_floor"]), 0, None))
        if not np.any(joint["theta"] < -2 * floor_se):
            break
        candidate_cut = 0.85 * float(rows.loc[fit_rows, "k_per_um"].max())
        candidate = fit_rows & (rows["k_per_um"] <= candidate_cut)
        if int(candidate.sum()) < n_floor + 4:
            break
        rows.loc[fit_rows & ~candidate, "attenuated"] = True
        fit_rows, k_cut = candidate, candidate_cut
        joint = _joint_fit(rows[fit_rows], params.floor_model)
    if k_cut is not None:
        warnings.append(f"modes with k = n pi / L above {k_cut:.3g} /um (half wavelength below "
                        f"{np.pi / k_cut:.3g} um) are smaller than thermal (the centreline is smoothed "
                        "there) and were not used")
    # Keep the floor only where the data show it (likelihood-ratio test at
    # 5 %): within the resolved modes a small floor is poorly determined and
    # fitting it anyway would cost up to a third of the precision of lp.
    if n_floor and np.isfinite(joint["x"]):
        without = _joint_fit(rows[fit_rows], "none")
        statistic = max(2 * (joint["loglik"] - without["loglik"]), 0.0)
        p_floor = float(stats.chi2.sf(statistic, n_floor))
        floor_test = {"floor_lr_statistic": statistic, "floor_p_value": p_floor,
                      "floor_kept": bool(p_floor < 0.05)}
        if p_floor >= 0.05:
            # A floor estimated positive but below detection may still be
            # real: add the squared shift of 1/lp that subtracting it would
            # make, so the interval covers both fits. (A negative estimate is
            # unphysical; dropping it is the constrained fit, no shift added.)
            cov = np.pad(without["cov"], ((0, n_floor), (0, n_floor)))
            floor_rows = _floor_columns(rows[fit_rows], params.floor_model) @ joint["theta"]
            if float(np.median(floor_rows)) > 0:
                cov[0, 0] += (joint["x"] - without["x"]) ** 2
            joint = dict(without, model=params.floor_model, theta=np.zeros(n_floor),
                         cov_floor=np.zeros((n_floor, n_floor)), cov=cov)
    noise = _floor_noise(rows, joint)
    rows["noise"] = noise
    x_fit = joint["x"]
    if np.isfinite(x_fit) and x_fit > 0:
        thermal = x_fit * rows["x_thermal"]
    else:
        thermal = np.maximum(rows["observed"] - noise, 0.0)
    rows["thermal"] = thermal
    rows["signal_fraction"] = thermal / np.maximum(thermal + np.maximum(noise, 0.0), 1e-300)
    rows["fitted"] = fit_rows

    if params.modes is None:
        rows["used"] = fit_rows & (rows["signal_fraction"] >= params.min_signal_fraction)
        if np.isfinite(joint["x"]):
            overall = _overall_from_joint(joint, params.confidence)
        else:
            overall = _fit_lp_fixed_floor(rows[rows["used"]], joint, params.confidence)
    else:
        chosen = rows["n"].isin(params.modes)
        rows["used"] = chosen & rows["admissible"] & ~rows["attenuated"]
        weak = rows[rows["used"] & (rows["signal_fraction"] < params.min_signal_fraction)]
        if len(weak):
            warnings.append(f"modes: mode(s) {sorted(set(weak['n'].astype(int)))} lie at or below the "
                            f"noise floor in some filaments (signal fraction < {params.min_signal_fraction:g})")
        unresolved = sorted(set(rows.loc[chosen & ~rows["admissible"], "n"].astype(int)))
        if unresolved:
            warnings.append(f"modes: mode(s) {unresolved} not resolved in some filaments (L/n < "
                            f"{params.min_half_wavelength_um:g} um or too few points) and not used there")
        overall = _fit_lp_fixed_floor(rows[rows["used"]], joint, params.confidence)
    used = rows[rows["used"]]
    if used.empty:
        warnings.append("no mode rises above the noise floor: lp cannot be measured from these shapes")
    elif not overall["x"] > 0:
        warnings.append("the modes are no larger than the noise floor: lp cannot be measured")
    if overall["inflated"]:
        warnings.append(f"mode variances scatter more than thermal noise and the floor allow (dispersion "
                        f"{overall['dispersion']:.2f}); the interval was widened by its square root")

    # Mode independence (thermal modes are uncorrelated), among the used modes.
    warnings.extend(_independence_warnings(measured, rows, params))

    modes_used = tuple(sorted(set(used["n"].astype(int))))
    highest = rows[rows["admissible"]].groupby("filament")["n"].max()
    few = [int(f) for f, g in used.groupby("filament") if len(g) < min(4, highest.get(f, 0))]
    if few:
        warnings.append(f"fewer than 4 usable modes in {len(few)} filament(s) (resolution, noise floor or "
                        "amplitude limit); their lp rests on few modes")

    filaments = []
    single_filament = len(measured) == 1
    for m in measured:
        own = rows["filament"] == m.filament
        fil_used = rows[own & rows["used"]]
        fil_fit_rows = rows[own & (rows["fitted"] if params.modes is None else rows["used"])]
        fit = overall if single_filament else _fit_lp_fixed_floor(fil_fit_rows, joint, params.confidence)
        mine = []
        status = "ok"
        if fil_used.empty:
            status = "no_mode_above_floor"
        elif not fit["x"] > 0:
            status = "below_noise_floor"
        if rows.loc[own & rows["admissible"], "mean_significant"].any():
            mine.append("mean shape not straight")
        tangent, _ = _lp_tangent([m])
        e2e = lp_from_end_to_end([m.length_um], [float(np.mean(m.end_to_end_sq))])
        # Independent shapes: those of the slowest (lowest) mode used.
        n_ind = float(fil_used.sort_values("n")["n_eff"].iloc[0]) if len(fil_used) else float("nan")
        filaments.append(FilamentPersistence(
            filament=m.filament, length_um=m.length_um, n_frames=len(m.frames), n_independent=n_ind,
            lp_um=fit["lp_um"], lp_se_um=fit["lp_se_um"], lp_ci95_um=tuple(fit["lp_ci"]),
            lp_tangent_um=tangent, lp_end_to_end_um=e2e,
            modes_used=tuple(int(n) for n in fil_used["n"]), centered=centered[m.filament],
            status=status, warnings=tuple(mine)))
    # lp from each mode of each filament alone (the floor subtracted): T / (M - floor).
    excess = rows["observed"] - rows["noise"]
    lp_mode = np.where(excess > 0, rows["x_thermal"] / excess.where(excess > 0, 1.0), np.nan)
    rows["lp_mode_um"] = np.where(rows["fitted"] | rows["used"], lp_mode, np.nan)

    by_mode = []
    for n, group in used.groupby("n"):
        fit = _fit_lp_fixed_floor(group, joint, params.confidence)
        by_mode.append({"n": int(n), "lp_um": fit["lp_um"], "lp_ci95_um": list(fit["lp_ci"]),
                        "n_filaments": int(len(group)),
                        "signal_fraction": float(group["signal_fraction"].median())})

    lp_tangent, tangent_table = _lp_tangent(measured)
    lengths = np.array([m.length_um for m in measured])
    msd = np.array([float(np.mean(m.end_to_end_sq)) for m in measured])
    counts = np.array([len(m.frames) for m in measured], dtype=float)
    lp_e2e = lp_from_end_to_end(lengths, msd, counts)

    n_independent = float(np.nansum([f.n_independent for f in filaments]))
    n_frames = int(len(set().union(*[set(m.frames.tolist()) for m in measured])))
    median_length = float(np.median(lengths))
    spacing = float(np.median([m.spacing_um for m in measured]))
    noise_floor = _noise_floor_summary(joint, median_length, spacing, modes_used or (1,), params)
    for label, value in (("tangent correlation", lp_tangent), ("end-to-end distance", lp_e2e)):
        lo, hi = overall["lp_ci"]
        if np.isfinite(value) and np.isfinite(lo) and not 0.5 * lo <= value <= 2 * hi:
            warnings.append(f"lp from the {label} ({value:.3g} um) disagrees with the modes "
                            f"({overall['lp_um']:.3g} um) by more than a factor of two beyond the interval")

    return PersistenceResult(
        lp_um=overall["lp_um"], lp_ci95_um=tuple(overall["lp_ci"]), lp_tangent_um=lp_tangent,
        lp_end_to_end_um=lp_e2e, modes_used=modes_used, noise_floor=noise_floor,
        n_filaments=len(measured), n_frames=n_frames, n_independent=n_independent, n_shapes=int(counts.sum()),
        warnings=tuple(warnings), lp_se_um=overall["lp_se_um"], filaments=tuple(filaments),
        by_mode=tuple(by_mode), modes=rows, tangent_correlation=tangent_table, params=params,
        fit={"floor_model": params.floor_model, "modes_fitted": int(rows["fitted"].sum()),
             "joint_lp_um": (1 / joint["x"]) if np.isfinite(joint["x"]) and joint["x"] > 0 else float("nan"),
             "dispersion": overall["dispersion"], "satterthwaite_dof": overall["nu"],
             "interval_widened": overall["inflated"], **floor_test})


def _noise_floor_summary(floor: dict, length: float, spacing: float, modes, params) -> dict:
    """The fitted floor in the units a user can judge (um), at the median length and spacing."""
    theta = np.asarray(floor["theta"], dtype=float)
    sd = np.sqrt(np.clip(np.diag(floor["cov_floor"]), 0, None)) if theta.size else np.zeros(0)
    if floor["model"] == "white":
        A, S = 4 * theta[0], theta[0] * spacing
        A_se, S_se = 4 * sd[0], sd[0] * spacing
    elif floor["model"] == "ends":
        A, S = theta
        A_se, S_se = sd
    else:
        A = S = A_se = S_se = 0.0
    n = np.arange(1, params.max_mode + 1)
    _, _, end, interior = _design(length, spacing, n, params.points_on_curve)
    per_mode = A * end + S * interior
    return {
        "model": "<A_n^2> = sinc^4(h)/(lp k^2) + A sinc^2(h) cos^2(h)/L + S sinc^2(h) (2 sin(h)/ds)^2, "
                 "k = n pi/L, h = k ds/2; unnormalised amplitudes A_n = sqrt(L) a_n (um); "
                 + {"white": "independent point errors eps: A = 4 eps^2, S = eps^2 ds",
                    "ends": "end-point term A and interior term S fitted separately",
                    "none": "no floor fitted"}[floor["model"]],
        "floor_model": floor["model"],
        "A_um2": float(A), "A_se_um2": float(A_se), "S_um3": float(S), "S_se_um3": float(S_se),
        # Equivalent rms point errors; a negative term means no measurable floor (0).
        "end_point_error_um": math.sqrt(max(float(A), 0.0) / 4),
        "point_error_um": math.sqrt(max(float(S), 0.0) / spacing) if spacing > 0 else float("nan"),
        "at_length_um": length, "point_spacing_um": spacing,
        "floor_by_mode_um": {int(k): float(v) for k, v in zip(n, per_mode)},
        "highest_mode_used": int(max(modes)),
        # False when the data show no floor (likelihood-ratio test) and it was set to zero.
        "detected": bool(theta.size and np.any(theta != 0)),
    }


def _independence_warnings(measured: list[_Measured], rows: pd.DataFrame, params: PersistenceParams) -> list[str]:
    """Pooled test that the used modes are uncorrelated, as thermal modes are.

    For each pair of modes and each filament, ``c_f = sum_t a1 a2 / sqrt(M1 M2)``
    (about the mean shape where the filament was analysed about it) has mean
    0 and variance about ``F^2 / nu`` under independence; ``z = sum c_f /
    sqrt(sum F^2 / nu)`` is standard normal. The largest ``|z|`` over pairs is
    compared with a Bonferroni limit at ``params.test_alpha``.
    """
    used = rows[rows["used"]]
    modes = sorted(set(used["n"].astype(int)))
    if len(modes) < 2:
        return []
    info = {(int(r.filament), int(r.n)): (float(r.observed), float(r.n_eff), r.centered == "mean")
            for r in used.itertuples()}
    worst_z, worst_pair, worst_r = 0.0, None, 0.0
    pairs = 0
    for i, n1 in enumerate(modes):
        for n2 in modes[i + 1:]:
            total, variance, products, frames = 0.0, 0.0, 0.0, 0
            for m in measured:
                k1, k2 = (m.filament, n1), (m.filament, n2)
                if k1 not in info or k2 not in info:
                    continue
                (m1, nu1, centred), (m2, nu2, _) = info[k1], info[k2]
                if m1 <= 0 or m2 <= 0:
                    continue
                a1, a2 = m.amplitudes[:, n1 - 1], m.amplitudes[:, n2 - 1]
                if centred:
                    a1, a2 = a1 - a1.mean(), a2 - a2.mean()
                c = float(np.sum(a1 * a2)) / math.sqrt(m1 * m2)
                total += c
                variance += a1.size**2 / max(min(nu1, nu2), 1.0)
                products += c
                frames += a1.size
            if variance <= 0:
                continue
            pairs += 1
            z = total / math.sqrt(variance)
            if abs(z) > abs(worst_z):
                worst_z, worst_pair, worst_r = z, (n1, n2), products / frames
    if worst_pair is None or abs(worst_z) <= stats.norm.isf(params.test_alpha / (2 * pairs)):
        return []
    n1, n2 = worst_pair
    return [f"modes {n1} and {n2} are correlated (r = {worst_r:.2f}, z = {worst_z:.1f}); thermal modes are "
            "independent: a flow, a drift or a tracking artefact is mixing them"]


# ---------------------------------------------------------------- outputs
def write_persistence_json(result: PersistenceResult, path, extra: dict | None = None) -> Path:
    """Write ``<stem>_persistence.json`` atomically (via :func:`actintrack.tables.write_meta`)."""
    from .tables import write_meta

    payload = result.to_dict()
    if extra:
        payload.update(extra)
    return write_meta(path, payload)


def _chi2_band(values: np.ndarray, nu: np.ndarray, level: float = 0.6827) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper error bars of mean squares with ``nu`` degrees of freedom (central ``level``)."""
    lo_q = stats.chi2.ppf((1 - level) / 2, nu) / nu
    hi_q = stats.chi2.ppf((1 + level) / 2, nu) / nu
    return values - values / hi_q, values / lo_q - values


def plot_mode_spectrum(result: PersistenceResult, path, title: str | None = None) -> Path:
    """Figure of the mode variances against n (or k) with the thermal line and the floor.

    One filament length (all within 10 %): against ``n``. Several lengths:
    against the wavenumber ``k = n pi / L``, where the thermal line
    ``1 / (lp k^2)`` is the same for all. Error bars are the 68 % intervals
    of a mean square with ``nu`` effective degrees of freedom. When the
    filaments have few frames each (a stack of snapshots), the used modes are
    also shown pooled in bins of ``k`` (mean of ``<A_n^2> lp k^2`` type
    ratios would hide the floor, so the bins average the variances
    themselves, weighted by ``nu``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.modes
    path = Path(path)
    fig, ax = plt.subplots(figsize=(6.0, 4.5), dpi=120)
    lengths = rows.groupby("filament")["length_um"].first()
    same_length = lengths.max() <= 1.1 * lengths.min()
    xcol = "n" if same_length else "k_per_um"
    used = rows[rows["used"] & (rows["observed"] > 0)]
    other = rows[~rows["used"] & (rows["observed"] > 0)]
    shown = rows[rows["fitted"] | rows["used"]]
    x_max = float(shown[xcol].max()) * 1.4 if len(shown) else float(rows[xcol].max())
    other = other[other[xcol] <= x_max]
    few_frames = len(used) and float(used["nu"].median()) < 5
    ax.plot(other[xcol], other["observed"], "o", mfc="none", color="C7", ms=3.5, alpha=0.5, label="not used")
    if len(used):
        if few_frames:
            ax.plot(used[xcol], used["observed"], ".", color="C0", ms=3, alpha=0.35, label="used (one filament)")
            edges = np.geomspace(used[xcol].min() * 0.999, used[xcol].max() * 1.001, 12)
            which = np.digitize(used[xcol], edges)
            centres, means, nus = [], [], []
            for b in np.unique(which):
                g = used[which == b]
                centres.append(float(np.exp(np.average(np.log(g[xcol]), weights=g["nu"]))))
                means.append(float(np.average(g["observed"], weights=g["nu"])))
                nus.append(float(g["nu"].sum()))
            centres, means, nus = map(np.asarray, (centres, means, nus))
            ax.errorbar(centres, means, yerr=_chi2_band(means, nus), fmt="s", color="C0", ms=5,
                        elinewidth=1, label="used, pooled in bins")
        else:
            ax.errorbar(used[xcol], used["observed"], yerr=_chi2_band(used["observed"].to_numpy(),
                                                                     used["nu"].to_numpy()),
                        fmt="o", color="C0", ms=4, alpha=0.8, elinewidth=0.8, label="used")
    floor = result.noise_floor
    lp = result.lp_um
    # Thermal line and floor at the median length and point spacing, over the fitted range.
    length = floor["at_length_um"]
    spacing = floor["point_spacing_um"]
    x_min = float(rows[xcol].min())
    xs = np.geomspace(x_min, x_max, 200)
    n = xs if same_length else xs * length / np.pi
    _, thermal, end, interior = _design(length, spacing, n, result.params.points_on_curve)
    noise = floor["A_um2"] * end + floor["S_um3"] * interior
    if np.isfinite(lp):
        lo, hi = result.lp_ci95_um
        ax.plot(xs, thermal / lp, "-", color="C3", label=f"thermal, lp = {lp:.3g} um")
        if np.isfinite(lo) and np.isfinite(hi):
            ax.fill_between(xs, thermal / hi, thermal / lo, color="C3", alpha=0.15, lw=0,
                            label=f"{100 * result.params.confidence:g} % interval")
        if np.any(noise > 0):
            ax.plot(xs, thermal / lp + noise, ":", color="C3", label="thermal + floor")
    if np.any(noise > 0):
        ax.plot(xs, np.where(noise > 0, noise, np.nan), "--", color="C2",
                label=f"noise floor (L = {length:.3g} um)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    # Keep the axes on the data that matter (single snapshots can be tiny by chance).
    top = [float(used["observed"].max())] if len(used) else []
    if np.isfinite(lp):
        top.append(float(thermal[0] / lp))
    low = [float(np.nanmin(np.where(thermal > 0, thermal, np.nan)) / lp)] if np.isfinite(lp) else []
    if len(used):
        low.append(float(np.quantile(used["observed"], 0.05)))
    if top and low:
        ax.set_ylim(0.2 * min(low), 5 * max(top))
    ax.set_xlabel("mode n" if same_length else "wavenumber k = n pi / L (1/um)")
    ax.set_ylabel("<A_n^2> (um)")
    ax.set_title(title or "Thermal mode variances")
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.part{path.suffix}")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
