"""Fixtures shared by the test files: the real images, and the sample movies processed once per session.

- ``real_data``: the folder ``../shared/data/real`` beside the repository
  (read-only real fluorescence images, see its README); a test that asks for
  it is skipped cleanly where the folder is absent (a fresh clone, CI).
- ``processed_sample``: ``processed_sample(stem, frames=None)`` is the output
  folder of ``process_movie`` on ``sample_data/<stem>.tif`` (no overlay),
  computed once per session and shared; tests that rewrite tables copy it
  first (``private_copy``).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: Where the real images lie (never copied into the repository).
REAL_DATA_DIR = REPO.parent / "shared" / "data" / "real"
SAMPLE_DATA_DIR = REPO / "sample_data"


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The real images' folder; skips the test when it is not there."""
    if not REAL_DATA_DIR.is_dir() or not any(REAL_DATA_DIR.glob("*.tif")):
        pytest.skip(f"real data not found at {REAL_DATA_DIR}")
    return REAL_DATA_DIR


@pytest.fixture(scope="session")
def processed_sample(tmp_path_factory):
    """``processed_sample(stem, frames=None) -> Path``: a sample movie processed once for the session."""
    done: dict = {}

    def get(stem: str, frames=None) -> Path:
        key = (stem, None if frames is None else tuple(frames))
        if key not in done:
            from actintrack.process import process_movie

            movie = SAMPLE_DATA_DIR / f"{stem}.tif"
            if not movie.exists():
                pytest.skip(f"{movie} is not in this checkout")
            out = tmp_path_factory.mktemp(f"sample_{stem}")
            process_movie(movie, out=out, overlay=False, quiet=True, frames=frames)
            done[key] = out
        return done[key]

    return get


def private_copy(folder: Path, tmp_path: Path, name: str) -> Path:
    """A copy of a shared processed folder that a test may rewrite."""
    copy = tmp_path / name
    shutil.copytree(folder, copy)
    return copy
