"""How many flips at mubar/c = 600 can be C while 90 % of those at 100 tumble: linear theory and sweeps.

The issue asks of the turn classifier, on sweeps at c = 13.26 (L = 10 um), N = 32, non-local: at
least 90 % tumbles at mubar/c = 100 and at least 85 % C at 600. Near the C-buckling threshold a
flip's buckle is thermal bending amplified by one passage through the compressional quadrant (by a
finite gain, :func:`actintrack.theory.flip_mode_gain`), so its amplitude is Gaussian: some flips at
600 stay as straight as a tumble, and no rule can call them C. This script measures that ceiling:

1. the thresholds at the sweep's c and the C mode's gain over one flip (linear response, local drag);
2. a Monte Carlo of that linear model, sampled as the sweep samples (a frame every 0.25 strain),
   scored with the classifier's statistic: the largest |a_1| after a 3-frame running median over
   the frames up to the end of the compressional passage (axis rotated <= 3 pi / 4), the turn
   window starting in equilibrium at the axis angle ``--start-deg``. Printed: the C share at 600 when the
   cut keeps 90 % of the flips at 100 below it, and the reverse;
3. for each sweep folder given (``actintrack sweep ... --centerlines``), the same frontier measured
   on the simulated flips with full-resolution shapes (a_1 of the stored centrelines, omega_raw),
   pooled over the folders, and the shares the current classifier gives.

Usage: python benchmarks/bench_c_share_ceiling.py [SWEEP_DIR ...]   (about 1 min for the theory,
plus about 20 s per sweep folder)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import scipy.linalg  # noqa: E402

from actintrack import shape, turns  # noqa: E402
from actintrack.tables import read_table  # noqa: E402
from actintrack.theory import c_mode_galerkin, c_mode_threshold, flip_mode_gain  # noqa: E402

#: The sweep's slenderness (L = 10 um, d = 8 nm).
SWEEP_C = 13.261797660592693
#: Strain between the sweep's frames, and the integration step of the Monte Carlo (as the simulator's).
FRAME_STRAIN, STEP_STRAIN = 0.25, 0.005


def linear_flip_statistic(mubar_over_c: float, c: float, n_flips: int, start_deg: float, rng,
                          count_from_deg: float = 0.0) -> np.ndarray:
    """The classifier's statistic (max 3-frame-median |a_1| / equilibrium rms) for linear-model flips.

    Frames whose axis angle lies above ``count_from_deg`` (closer to the flow direction) enter the
    running median but not the maximum.
    """
    g = c_mode_galerkin(c, 3)
    n = g.betas.size
    rate = mubar_over_c * c / (c + 2.0)  # strain per unit of tau / (c + 2)
    h = STEP_STRAIN / rate
    lam = np.diag(g.betas**4)
    stop = -0.75 * math.pi  # the end of the compressional passage, as TurnParams.compressional_extent_rad
    cot0 = 1.0 / math.tan(math.radians(start_deg))
    strain_total = 1.0 / math.tan(stop) - cot0
    n_steps = int(math.ceil(strain_total / STEP_STRAIN))
    a = rng.standard_normal((n_flips, n)) / g.betas**2  # equilibrium, per unit L/lp
    record = np.empty((n_steps + 1, n_flips))
    record[0] = a[:, 0]
    angles = np.arctan2(-1.0, -(cot0 + STEP_STRAIN * np.arange(n_steps + 1)))
    for k in range(n_steps):
        x = cot0 + (k + 0.5) * STEP_STRAIN
        theta = math.atan2(-1.0, -x)  # cot(theta) = cot(theta0) + strain, theta in (-pi, 0)
        kmat = -lam - mubar_over_c * math.sin(2 * theta) * g.coupling
        # exact step of the frozen linear SDE (Van Loan): transition and noise covariance
        block = np.zeros((2 * n, 2 * n))
        block[:n, :n], block[:n, n:], block[n:, n:] = -kmat, 2.0 * np.eye(n), kmat.T
        e = scipy.linalg.expm(block * h)
        phi = e[n:, n:].T
        q = phi @ e[:n, n:]
        q = 0.5 * (q + q.T)
        a = a @ phi.T + rng.standard_normal((n_flips, n)) @ np.linalg.cholesky(q + 1e-300 * np.eye(n)).T
        record[k + 1] = a[:, 0]
    per_frame = int(round(FRAME_STRAIN / STEP_STRAIN))
    offsets = rng.integers(0, per_frame, n_flips)
    out = np.empty(n_flips)
    for i in range(n_flips):
        frames = record[offsets[i]::per_frame, i]
        counted = angles[offsets[i]::per_frame] <= math.radians(count_from_deg)
        med = turns._running_median(frames, 3)
        out[i] = np.max(np.abs(med)[counted], initial=0.0) * g.betas[0] ** 2  # in equilibrium rms
    return out


def frontier(low: np.ndarray, high: np.ndarray, larger_is_bent: bool = True) -> tuple[float, float]:
    """(C share at the high flow when 90 % at the low flow lie below the cut, tumble share when 85 % above)."""
    sign = 1.0 if larger_is_bent else -1.0
    low, high = sign * np.asarray(low), sign * np.asarray(high)
    cut90 = np.quantile(low, 0.9)
    cut85 = np.quantile(high, 0.15)
    return float(np.mean(high > cut90)), float(np.mean(low <= cut85))


def sweep_flips(root: Path) -> pd.DataFrame:
    """Per complete flip of a sweep at mubar/c = 100 and 600: the statistics and the classifier's call."""
    rows = []
    params = turns.TurnParams()
    for task in sorted((root / "tasks").iterdir()):
        point = json.loads((task / "result.json").read_text())["params"]["point"]
        if point["mubar_over_c"] not in (100.0, 600.0):
            continue
        frames = read_table(next(task.glob("*_frames.csv")))
        lines_table = read_table(next(task.glob("*_centerlines.csv")))
        called = turns.classify_turns(frames, lines_table)
        series = turns._series(frames, 0, params)
        turns._annotate(series, params)
        lines = turns._centerline_lookup(lines_table, 0)
        a1 = np.array([shape.tangent_modes(lines[int(f)], 1)[0] if int(f) in lines else np.nan
                       for f in series.frame])
        omega_raw = frames.set_index("frame").loc[series.frame, "omega_raw"].to_numpy(float)
        for t in turns._turn_windows(series, params):
            if t.open_start or t.open_end or not np.isfinite(t.half_turns) or abs(t.half_turns) != 1:
                continue
            mask = turns._compressional(series, t, series.band[t.ev_start - 1], float(np.sign(t.half_turns)),
                                        params)
            w = slice(t.start, t.stop + 1)
            regime = called.loc[called["event_frame_start"] == series.frame[t.ev_start], "regime"]
            rows.append({"mubar_over_c": point["mubar_over_c"], "lp_over_l": point["lp_over_l"],
                         "a1": np.nanmax(np.abs(turns._running_median(a1[w], 3))[mask]),
                         "omega_raw": np.nanmin(turns._running_median(omega_raw[w], 3)[mask]),
                         "regime": regime.iloc[0] if len(regime) else "?"})
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", type=Path, nargs="*", help="sweep folders with centrelines")
    parser.add_argument("--flips", type=int, default=2000, help="Monte Carlo flips per flow [2000]")
    parser.add_argument("--start-deg", type=float, default=-5.0,
                        help="axis angle where the turn window starts, in equilibrium [-5]")
    args = parser.parse_args(argv)
    c = SWEEP_C
    print(f"c = {c:.3f}: C threshold mubar/c = {c_mode_threshold(c):.1f} (local, continuum), "
          f"{c_mode_threshold(None):.1f} (large c)")
    print("C-mode gain over one flip (rms / thermal rms, linear response, local drag):")
    for mbc in (100, 200, 340, 600, 1000):
        f = flip_mode_gain(mbc, c)
        at = {d: float(np.interp(-math.radians(d), f.angle_rad[::-1], f.gain[::-1])) for d in (45, 90, 135)}
        print(f"  mubar/c {mbc:5d}: peak {f.peak:6.2f}; at -45 / -90 / -135 deg {at[45]:.2f} / {at[90]:.2f} / "
              f"{at[135]:.2f}")
    rng = np.random.default_rng(1)
    low = linear_flip_statistic(100.0, c, args.flips, args.start_deg, rng)
    high = linear_flip_statistic(600.0, c, args.flips, args.start_deg, rng)
    share_c, share_t = frontier(low, high)
    print(f"linear model, {args.flips} flips each, window from {args.start_deg:g} deg: statistic median "
          f"{np.median(low):.2f} (100) / {np.median(high):.2f} (600) thermal rms; 10 % of the flips at 600 "
          f"below {np.quantile(high, 0.1):.2f}")
    print(f"  cut keeping 90 % tumbles at 100 -> {100 * share_c:.0f} % C at 600; cut giving 85 % C at 600 -> "
          f"{100 * share_t:.0f} % tumbles at 100")
    if not args.sweeps:
        return 0
    table = pd.concat([sweep_flips(root) for root in args.sweeps], ignore_index=True)
    print(f"simulated flips ({', '.join(str(p) for p in args.sweeps)}), full-resolution statistics:")
    for lp, g in table.groupby("lp_over_l"):
        low, high = g[g.mubar_over_c == 100], g[g.mubar_over_c == 600]
        fa = frontier(low["a1"], high["a1"])
        fo = frontier(low["omega_raw"], high["omega_raw"], larger_is_bent=False)
        print(f"  lp/L {lp:g}: {len(low)} / {len(high)} flips; a_1 cut at 90 % tumbles -> {100 * fa[0]:.0f} % C, "
              f"at 85 % C -> {100 * fa[1]:.0f} % tumbles; omega_raw: {100 * fo[0]:.0f} % C, {100 * fo[1]:.0f} % "
              f"tumbles; classifier: {100 * np.mean(low.regime == 'tumble'):.0f} % tumble, "
              f"{100 * np.mean(high.regime == 'C'):.0f} % C")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
