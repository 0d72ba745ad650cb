"""The result of a run, and its tables in the image pipeline's schema."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from actintrack.tables import (
    centerline_rows,
    centerlines_table,
    frame_row,
    frames_table,
    write_meta,
    write_table,
)

from .params import SimulationParams

__all__ = ["Trajectory"]

#: Observables replaced by their value at the optical resolution, and the columns that keep the raw value.
_RAW_COLUMNS = {"energy": "energy_raw", "energy_kT": "energy_kT_raw", "omega": "omega_raw",
                "chi_rad": "chi_raw_rad", "end_to_end_um": "end_to_end_raw_um"}


@dataclass
class Trajectory:
    """Saved frames of a simulation.

    Attributes
    ----------
    params : SimulationParams
        The parameters of the run.
    times : (n_out,) array
        Time of each frame in relaxation times ``8 pi mu L^4 / B``.
    centerlines : (n_out, N, 2) array
        Node positions in units of the contour length L (dimensionless).
    info : dict
        How the run went: scheme, dt, steps, wall time, ...
    """

    params: SimulationParams
    times: np.ndarray
    centerlines: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def strain(self) -> np.ndarray:
        """``mubar t`` of each frame (NaN without flow: there is no strain to count)."""
        if self.params.mubar > 0:
            return self.params.mubar * self.times
        return np.full_like(self.times, np.nan)

    @property
    def n_frames(self) -> int:
        return int(self.times.shape[0])

    def centerlines_um(self, length_um: float | None = None) -> np.ndarray:
        """Centrelines scaled to micrometres (default ``params.length_um``)."""
        length = self.params.length_um if length_um is None else float(length_um)
        return self.centerlines * length

    def frames_table(self, length_um: float | None = None, lp_um: float | None = None,
                     shear_rate: float | None = None, resolution=None):
        """Frames table (``actintrack.tables.FRAMES_COLUMNS``), observables from ``actintrack.shape``.

        By default the observables are those of the model's own shape (every
        bending mode of its chain). With ``resolution`` they are what
        ``process`` would report for the filament filmed
        (:func:`actintrack.resolution.resolved_observables`): ``energy``,
        ``energy_kT``, ``omega``, ``chi_rad`` and ``end_to_end_um`` of the
        centreline low-passed to the optical resolution, on the experiment's
        scale, and the model's values kept in ``energy_raw``,
        ``energy_kT_raw``, ``omega_raw``, ``chi_raw_rad`` and
        ``end_to_end_raw_um`` after the standard columns.

        Parameters
        ----------
        length_um : float, optional
            Contour length in um used to scale positions (default ``params.length_um``).
        lp_um : float, optional
            Persistence length in um for ``energy_kT``; default ``lp_over_l * length_um``
            when the run has noise, else ``energy_kT`` is NaN.
        shear_rate : float, optional
            Shear rate in 1/s; if given, ``time_s = strain / shear_rate``, else NaN.
        resolution : actintrack.resolution.OpticalResolution, optional
            The microscope to see the filament with (in um, so ``length_um``
            matters); None: the raw observables only.
        """
        length = self.params.length_um if length_um is None else float(length_um)
        if lp_um is None and math.isfinite(self.params.lp_over_l):
            lp_um = self.params.lp_over_l * length
        strain = self.strain
        if shear_rate is not None and self.params.mubar > 0:
            time_s = strain / float(shear_rate)
        else:
            time_s = np.full_like(strain, np.nan)
        rows = [frame_row(k, 0, self.centerlines[k] * length, time_s=float(time_s[k]),
                          strain=float(strain[k]), lp_um=lp_um)
                for k in range(self.n_frames)]
        if resolution is not None:
            from actintrack.resolution import resolved_observables

            for k, row in enumerate(rows):
                seen = resolved_observables(self.centerlines[k] * length, resolution, lp_um=lp_um)
                for name, raw_name in _RAW_COLUMNS.items():
                    row[raw_name] = row[name]
                    row[name] = seen[name]
        return frames_table(rows)

    def centerlines_table(self, length_um: float | None = None):
        """Centreline table (``actintrack.tables.CENTERLINES_COLUMNS``) in micrometres."""
        length = self.params.length_um if length_um is None else float(length_um)
        return centerlines_table(centerline_rows(k, 0, self.centerlines[k] * length)
                                 for k in range(self.n_frames))

    def meta(self) -> dict:
        """What ``meta.json`` records: every parameter, the seed, the run's facts, the units."""
        return {
            "kind": "simulation",
            "params": self.params.to_dict(),
            "seed": self.params.seed,
            "run": self.info,
            "units": {
                "time": "strain = mubar t (frames table); t in relaxation times 8 pi mu L^4 / B",
                "positions": f"um, for a contour length of {self.params.length_um} um",
            },
        }

    def write(self, out_dir, stem: str = "simulation", parquet: bool = False, resolution=None) -> dict:
        """Write ``<stem>_frames``, ``<stem>_centerlines``, ``<stem>_turns`` and ``<stem>_meta.json``.

        ``resolution`` (an ``actintrack.resolution.OpticalResolution``) puts
        the frames table, and the turns classified from it, on the scale of a
        movie (see :meth:`frames_table`); meta.json records it.

        The turns table (regimes and order parameters, ``actintrack.turns``)
        is written for runs with a flow; a run without flow has no turns and
        its meta.json says so. Returns a dict of the paths written.
        """
        from actintrack import turns as _turns

        out = Path(out_dir)
        frames_df = self.frames_table(resolution=resolution)
        lines_df = self.centerlines_table()
        paths = {
            "frames": write_table(frames_df, out / f"{stem}_frames.csv", parquet=parquet),
            "centerlines": write_table(lines_df, out / f"{stem}_centerlines.csv", parquet=parquet),
        }
        meta = self.meta()
        meta["observed_resolution"] = resolution.to_dict() if resolution is not None else None
        if self.params.mubar > 0:
            paths["turns"] = _turns.write_turns(frames_df, lines_df, out, stem, parquet=parquet)
            meta["turns"] = _turns.turn_params_dict()
        else:
            meta["turns"] = "not classified: no flow (mubar = 0)"
        meta["outputs"] = {key: path.name for key, path in paths.items()}
        paths["meta"] = write_meta(out / f"{stem}_meta.json", meta)
        return paths
