"""Every bad input and fault, for every subcommand: one line on stderr, its exit code, nothing lost (issue 18).

The matrix runs each subcommand (process, simulate, shear, theory,
persistence, compare, sweep, batch) against the bad inputs and faults that
apply to it and checks, for each case: the exit code (2 bad input or output
location, 3 numerical failure, 130 SIGINT, 143 SIGTERM), exactly one
non-empty line on stderr that names the cause, no traceback, and the state
of the output folder (nothing written after a bad input; the earlier outputs
byte for byte after a failed, interrupted or refused run; no staging folder
or lock file left beside it).

Most cases call :func:`actintrack.cli.main` in this process (the same code
path as the console script, without an interpreter start per case); the
signals and the concurrent runs use real child processes. Full-disk and
read-only cases mount a small tmpfs and need root and ``mount``; they skip
cleanly otherwise.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from actintrack.cli import main

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_data"
MOVIE = SAMPLE / "c_buckle.tif"  # 36 frames of 128 x 128 px, calibrated
FRAMES = SAMPLE / "c_buckle_truth_frames.csv"
LINES = SAMPLE / "c_buckle_truth_centerlines.csv"
OTHER_FRAMES = SAMPLE / "u_turn_truth_frames.csv"


# ----------------------------------------------------------------------------- helpers

def run_cli(argv: list[str], cwd: Path | None = None) -> tuple[int, str, str]:
    """``actintrack ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    previous_term = signal.getsignal(signal.SIGTERM)
    old_cwd = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with warnings.catch_warnings(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in argv])
            except SystemExit as exc:  # argparse
                code = exc.code
    finally:
        os.chdir(old_cwd)
        signal.signal(signal.SIGTERM, previous_term)  # main() installs its own
    return code, out.getvalue(), err.getvalue()


def one_line(stderr: str, *words: str) -> str:
    """The single non-empty stderr line, checked to hold every word (case-insensitive)."""
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{stderr}"
    for word in words:
        assert word.lower() in lines[0].lower(), f"{word!r} not in {lines[0]!r}"
    return lines[0]


def snapshot(folder: Path) -> dict:
    """{relative path: bytes} of every file under ``folder`` (folders as None).

    Leaves out ``.actintrack.lock``, the lock that sweep and batch keep inside their folder (it
    names the last run's process and time by design).
    """
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*")) if p.name != ".actintrack.lock"}


def strays(parent: Path, keep: set[str]) -> list[str]:
    """Entries of ``parent`` other than ``keep``: staging folders, set-aside folders, lock files."""
    return sorted(p.name for p in parent.iterdir() if p.name not in keep)


def child(argv: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "actintrack", *map(str, argv)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_for(predicate, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (rc {proc.returncode}) before the moment waited for:\n"
                                 + proc.stderr.read().decode()[-3000:])
        assert time.monotonic() < deadline, "timed out waiting for the run to get going"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> dict:
    """Bad input files: empty, random bytes, truncated, of the wrong type."""
    d = tmp_path_factory.mktemp("bad_inputs")
    rng = np.random.default_rng(18)
    files = {"missing_tif": d / "missing.tif", "missing_csv": d / "missing.csv", "missing_toml": d / "missing.toml"}
    for ext in ("tif", "csv", "toml"):
        (d / f"empty.{ext}").write_bytes(b"")
        (d / f"random.{ext}").write_bytes(rng.bytes(4096))
        files[f"empty_{ext}"] = d / f"empty.{ext}"
        files[f"random_{ext}"] = d / f"random.{ext}"
    movie = MOVIE.read_bytes()
    (d / "truncated.tif").write_bytes(movie[: len(movie) // 2])
    for name, source in (("truncated_centerlines.csv", LINES), ("truncated_frames.csv", FRAMES)):
        text = source.read_bytes()
        cut = text[: len(text) // 2]
        # a cut in the middle of a row (the case a short copy produces), not on a line end
        assert not cut.endswith(b"\n") and cut.rsplit(b"\n", 1)[-1].count(b",") < text.split(b"\n")[0].count(b",")
        (d / name).write_bytes(cut)
    (d / "table.tif").write_bytes(LINES.read_bytes())  # a CSV named like a movie
    (d / "movie.csv").write_bytes(movie)  # a movie named like a table
    (d / "folder.tif").mkdir()
    (d / "notes.txt").write_text("not an input\n")
    (d / "frames.toml").write_bytes(FRAMES.read_bytes())  # a table given as a TOML file
    # TOML files cut in the middle of a value, as a short copy leaves them
    (d / "truncated_sweep.toml").write_text('[sweep]\nmu_bar_over_c = [100, 300, 10')
    (d / "truncated_campaign.toml").write_text(f'[[movies]]\npath = "{MOVIE}')
    for key in ("truncated_tif", "truncated_centerlines_csv", "truncated_frames_csv", "table_tif", "movie_csv",
                "folder_tif", "notes_txt", "frames_toml", "truncated_sweep_toml", "truncated_campaign_toml"):
        stem, ext = key.rsplit("_", 1)
        files[key] = d / f"{stem}.{ext}"
    return files


# ----------------------------------------------------------------------------- bad inputs and options

# (id, argv with {placeholders}, exit code, words the message must hold). {out} is a fresh folder
# that must stay absent; the other names are the files of the `bad` fixture.
BAD = [
    # process
    ("process-missing", "process {missing_tif}", 2, ["missing.tif", "no such file"]),
    ("process-empty", "process {empty_tif}", 2, ["empty.tif", "not a tiff"]),
    ("process-random", "process {random_tif}", 2, ["random.tif", "not a tiff"]),
    ("process-truncated", "process {truncated_tif}", 2, ["truncated.tif", "truncated"]),
    ("process-wrong-type-csv-as-tif", "process {table_tif}", 2, ["table.tif", "not a tiff"]),
    ("process-wrong-type-folder", "process {folder_tif}", 2, ["folder.tif", "folder"]),
    ("process-wrong-type-txt", "process {notes_txt}", 2, ["notes.txt", "not a tiff"]),
    ("process-frames-out-of-range", "process {movie} --frames 50:60", 2, ["--frames", "outside"]),
    ("process-frames-empty-range", "process {movie} --frames 3:1", 2, ["--frames", "no frames"]),
    ("process-frames-malformed", "process {movie} --frames 1:2:3", 2, ["--frames", "A:B"]),
    ("process-pixel-size-negative", "process {movie} --pixel-size -1", 2, ["--pixel-size", "positive"]),
    ("process-blur-negative", "process {movie} --blur-sigma -1", 2, ["blur_sigma", ">= 0"]),
    ("process-max-gap-negative", "process {movie} --max-gap -2", 2, ["max_gap", ">= 0"]),
    ("process-overlay-every-zero", "process {movie} --overlay-every 0", 2, ["--overlay-every", ">= 1"]),
    ("process-channel-absent", "process {movie} --channel 3", 2, ["--channel 3", "single channel"]),
    ("process-threshold-word", "process {movie} --threshold bright", 2, ["--threshold", "otsu"]),
    ("process-select-malformed", "process {movie} --select 1", 2, ["--select", "X,Y"]),
    ("process-not-a-number", "process {movie} --max-gap two", 2, ["--max-gap", "invalid int"]),
    ("process-shear-and-channel", "process {movie} --shear-rate 1 --flow-rate-nl-s 2 --y-um 10", 2,
     ["--shear-rate", "not both"]),
    ("process-channel-without-flow", "process {movie} --width-um 100", 2, ["--width-um", "--flow-rate-nl-s"]),
    # simulate
    ("simulate-n-too-small", "simulate --n 4", 2, ["--n", "at least 8"]),
    ("simulate-n-too-large", "simulate --n 5000", 2, ["--n", "at most"]),
    ("simulate-dt-negative", "simulate --dt -1", 2, ["--dt", "> 0"]),
    ("simulate-lp-zero", "simulate --lp-over-l 0", 2, ["--lp-over-l", "> 0"]),
    ("simulate-lp-not-a-number", "simulate --lp-over-l abc", 2, ["--lp-over-l", "number"]),
    ("simulate-aspect-out-of-range", "simulate --aspect-ratio 2", 2, ["--aspect-ratio", "between"]),
    ("simulate-seed-negative", "simulate --seed -1", 2, ["--seed", ">= 0"]),
    ("simulate-strain-without-flow", "simulate --strain 2", 2, ["--strain", "flow"]),
    ("simulate-relaxation-with-flow", "simulate --mu-bar 10 --relaxation-times 1", 2, ["--relaxation-times"]),
    ("simulate-mubar-and-mubar-over-c", "simulate --mu-bar 1 --mu-bar-over-c 1", 2, ["--mu-bar-over-c", "not allowed"]),
    ("simulate-c-and-aspect", "simulate --c 10 --aspect-ratio 0.01", 2, ["--aspect-ratio", "not allowed"]),
    # a numerical failure, not a bad input: steps of 5/mubar outrun the explicit flow term
    ("simulate-blow-up", "simulate --mu-bar 1e5 --c 15 --n 24 --initial-angle-deg -10 --perturbation 0.05 "
                         "--strain 20 --output-every 5 --dt 5e-5 --mobility local", 3, ["smaller dt"]),
    # shear
    ("shear-y-outside", "shear --flow-rate-nl-s 1 --y-um 200", 2, ["--y-um", "outside"]),
    ("shear-flow-negative", "shear --flow-rate-nl-s -1 --y-um 20", 2, ["--flow-rate-nl-s", "positive"]),
    ("shear-z-outside", "shear --flow-rate-nl-s 1 --y-um 20 --z-um 900", 2, ["--z-um", "outside"]),
    ("shear-velocity-too-fast", "shear --flow-rate-nl-s 1 --velocity-um-s 1e9", 2, ["--velocity-um-s", "maximum"]),
    ("shear-y-and-velocity", "shear --flow-rate-nl-s 1 --y-um 20 --velocity-um-s 3", 2, ["--velocity-um-s", "not allowed"]),
    ("shear-flow-missing", "shear --y-um 20", 2, ["--flow-rate-nl-s", "required"]),
    ("shear-length-negative", "shear --flow-rate-nl-s 1 --y-um 20 --length-um -3", 2, ["--length-um", "positive"]),
    ("shear-not-a-number", "shear --flow-rate-nl-s fast --y-um 20", 2, ["--flow-rate-nl-s", "invalid float"]),
    # theory
    ("theory-c-too-small", "theory --c 1", 2, ["--c", "c > 2"]),
    ("theory-length-negative", "theory --length-um -1", 2, ["--length-um", "positive"]),
    ("theory-length-too-short", "theory --length-um 0.01", 2, ["--length-um", "too short"]),
    ("theory-mubar-over-c-without-c", "theory --mu-bar-over-c 1", 2, ["--mu-bar-over-c", "--c"]),
    ("theory-mubar-without-length", "theory --mu-bar 100", 2, ["--mu-bar", "--length-um"]),
    ("theory-mubar-and-mubar-over-c", "theory --mu-bar 1 --mu-bar-over-c 1", 2, ["--mu-bar-over-c", "not allowed"]),
    # persistence
    ("persistence-missing", "persistence {missing_csv}", 2, ["missing.csv", "no such file"]),
    ("persistence-empty", "persistence {empty_csv}", 2, ["empty.csv", "cannot read"]),
    ("persistence-random", "persistence {random_csv}", 2, ["random.csv", "cannot read"]),
    ("persistence-truncated", "persistence {truncated_centerlines_csv}", 2, ["truncated_centerlines.csv", "truncated"]),
    ("persistence-random-movie", "persistence {random_tif}", 2, ["random.tif", "not a tiff"]),
    ("persistence-wrong-type-frames", "persistence {frames}", 2, ["c_buckle_truth_frames.csv", "not a centrelines"]),
    ("persistence-wrong-type-txt", "persistence {notes_txt}", 2, ["notes.txt", "expected a movie"]),
    ("persistence-wrong-type-movie-as-csv", "persistence {movie_csv}", 2, ["movie.csv", "cannot read"]),
    ("persistence-modes-malformed", "persistence {lines} --modes abc", 2, ["--modes", "comma list"]),
    ("persistence-max-mode-zero", "persistence {lines} --max-mode 0", 2, ["--max-mode", "at least 1"]),
    ("persistence-min-length-excludes-all", "persistence {lines} --min-length-um 100", 2, ["--min-length-um"]),
    ("persistence-movie-option-for-table", "persistence {lines} --pixel-size 1", 2, ["--pixel-size", "movies"]),
    # compare
    ("compare-missing", "compare {missing_tif} --shear-rate 1", 2, ["missing.tif", "no such file"]),
    ("compare-random-movie", "compare {random_tif} --shear-rate 1", 2, ["random.tif", "not a tiff"]),
    ("compare-truncated-movie", "compare {truncated_tif} --shear-rate 1", 2, ["truncated.tif", "truncated"]),
    ("compare-empty-table", "compare {empty_csv} {frames} --shear-rate 1", 2, ["empty.csv", "cannot read"]),
    ("compare-random-table", "compare {random_csv} {frames} --shear-rate 1", 2, ["random.csv", "cannot read"]),
    ("compare-truncated-table", "compare {truncated_frames_csv} {frames} --shear-rate 1", 2,
     ["truncated_frames.csv", "truncated"]),
    ("compare-missing-table", "compare {missing_csv} {frames}", 2, ["missing.csv", "no such file"]),
    ("compare-wrong-type-centerlines", "compare {lines} {frames} --shear-rate 1", 2, ["not a frames table"]),
    ("compare-mixed-inputs", "compare {movie} {frames} --shear-rate 1", 2, ["inputs", "one movie"]),
    ("compare-one-table", "compare {frames} --shear-rate 1", 2, ["another table"]),
    ("compare-no-shear-rate", "compare {movie}", 2, ["shear rate", "--shear-rate"]),
    ("compare-shear-zero", "compare {movie} --shear-rate 0", 2, ["--shear-rate", "non-zero"]),
    ("compare-seeds-zero", "compare {movie} --shear-rate 1 --seeds 0", 2, ["--seeds"]),
    ("compare-shear-and-channel", "compare {movie} --shear-rate 1 --flow-rate-nl-s 1 --y-um 3", 2, ["not both"]),
    ("compare-channel-option-for-tables", "compare {frames} {other_frames} --y-um 3", 2, ["--y-um", "only for a movie"]),
    ("compare-pixel-units", "compare {movie} --shear-rate 1 --pixel-units", 2, ["--pixel-units"]),
    # sweep
    ("sweep-missing-file", "sweep {missing_toml}", 2, ["missing.toml", "not found"]),
    ("sweep-random-file", "sweep {random_toml}", 2, ["random.toml", "not valid toml"]),
    ("sweep-wrong-type-file", "sweep {frames_toml}", 2, ["frames.toml", "toml"]),
    ("sweep-truncated-file", "sweep {truncated_sweep_toml}", 2, ["truncated_sweep.toml", "not valid toml"]),
    ("sweep-grid-not-a-number", "sweep --mu-bar-over-c abc", 2, ["mu_bar_over_c", "number"]),
    ("sweep-grid-negative", "sweep --mu-bar-over-c -1", 2, ["mu_bar_over_c", "positive"]),
    ("sweep-seeds-zero", "sweep --seeds 0", 2, ["seeds", "at least 1"]),
    ("sweep-n-too-small", "sweep --n 2", 2, ["n", "at least 8"]),
    ("sweep-strain-negative", "sweep --strain -1", 2, ["strain", "positive"]),
    ("sweep-workers-negative", "sweep --workers -1 --mu-bar-over-c 1 --seeds 1", 2, ["--workers", ">= 0"]),
    ("sweep-scheduler-and-cluster", "sweep --scheduler tcp://x:1 --cluster slurm", 2, ["--cluster", "not allowed"]),
    ("sweep-cluster-config-alone", "sweep --cluster-config {notes_txt}", 2, ["--cluster-config", "--cluster"]),
    ("sweep-no-out", "sweep --no-out-placeholder", 2, ["--out"]),
    # batch
    ("batch-missing", "batch {missing_tif}", 2, ["missing.tif", "no such movie"]),
    ("batch-empty-campaign", "batch {empty_toml}", 2, ["empty.toml", "no movies"]),
    ("batch-random-campaign", "batch {random_toml}", 2, ["random.toml", "toml"]),
    ("batch-truncated-campaign", "batch {truncated_campaign_toml}", 2, ["truncated_campaign.toml", "toml"]),
    ("batch-empty-manifest", "batch {empty_csv}", 2, ["empty.csv", "no rows"]),
    ("batch-random-manifest", "batch {random_csv}", 2, ["random.csv", "manifest"]),
    ("batch-wrong-type-txt", "batch {notes_txt}", 2, ["notes.txt", "not a tiff"]),
    ("batch-glob-matches-nothing", "batch {nomatch}", 2, ["nomatch", "matches no file"]),
    ("batch-pixel-units", "batch {movie} --pixel-units", 2, ["--pixel-units"]),
    ("batch-frames-malformed", "batch {movie} --frames 1:2:3", 2, ["--frames", "A:B"]),
    ("batch-workers-negative", "batch {movie} --workers -1", 2, ["--workers", ">= 0"]),
]

_HAS_OUT = ("process", "simulate", "persistence", "compare", "sweep", "batch")


@pytest.mark.parametrize("argv, code, words", [pytest.param(a, c, w, id=i) for i, a, c, w in BAD])
def test_bad_input_is_one_line_and_writes_nothing(argv, code, words, bad, tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    out = work / "out"
    names = dict({k: str(v) for k, v in bad.items()}, movie=MOVIE, frames=FRAMES, lines=LINES,
                 other_frames=OTHER_FRAMES, nomatch=str(bad["notes_txt"].parent / "nomatch*.tif"))
    args = [part.format(**names) for part in argv.split()]
    command = args[0]
    if "--no-out-placeholder" in args:
        args.remove("--no-out-placeholder")
    elif command in _HAS_OUT:
        args += ["--out", str(out)]
    if command in ("process", "simulate", "persistence", "compare", "sweep", "batch"):
        args.append("--quiet")
    if command in ("sweep", "batch"):
        args += ["--workers", "0"] if "--workers" not in args else []
    code_got, _, stderr = run_cli(args, cwd=work)
    one_line(stderr, *words)
    assert code_got == code, stderr
    # nothing written: no output folder, no staging folder, no lock file (a sweep or campaign that
    # failed on its options does not get as far as its folder either)
    assert strays(work, keep=set()) == [], f"left behind: {strays(work, keep=set())}"


# A sweep or campaign goes on when one of its runs fails: exit code 1, one line naming the first
# failure, the reason in errors/<name>.json, no result folder for it and nothing half-written.
TASK_FAILURES = [
    ("batch-random-movie", "batch {random_tif} --shear-rate 1 --no-report", "random", ["random.tif", "not a tiff"]),
    ("batch-truncated-movie", "batch {truncated_tif} --shear-rate 1 --no-report", "truncated",
     ["truncated.tif", "truncated"]),
    # a numerical failure inside a run: steps of ~5/mubar outrun the explicit flow term (not retried:
    # the same seed and step fail the same way)
    ("sweep-run-blows-up", "sweep --mu-bar-over-c 7000 --lp-over-l 2 --seeds 1 --dt 5e-5 --mobility local --n 24 "
                           "--strain 20 --output-every 5 --initial-angle-deg -10 --no-figures",
     "mbc7000_lpL2_r0", ["SimulationBlowUpError", "smaller dt"]),
]


@pytest.mark.parametrize("argv, name, words", [pytest.param(a, n, w, id=i) for i, a, n, w in TASK_FAILURES])
def test_a_failed_run_of_a_sweep_or_campaign(argv, name, words, bad, tmp_path):
    import json

    out = tmp_path / "out"
    args = [part.format(**{k: str(v) for k, v in bad.items()}) for part in argv.split()]
    code, _, stderr = run_cli([*args, "--workers", "0", "--quiet", "--out", out], cwd=tmp_path)
    one_line(stderr, "1 of 1", "failed", *words)
    assert code == 1
    record = json.loads((out / "errors" / f"{name}.json").read_text())
    assert record["status"] == "failed" and record["attempts"] == 1
    results = out / ("tasks" if args[0] == "sweep" else "movies")
    assert not (results / name).exists()
    assert not any((out / ".staging").glob("*"))
    assert strays(tmp_path, {"out"}) == []


# ----------------------------------------------------------------------------- output locations

# A good, small run of each subcommand that writes files: (argv before --out, argv of a rerun
# that writes different outputs).
GOOD = {
    "process": (["process", MOVIE, "--frames", "0:3", "--no-overlay"], ["--frames", "0:2"]),
    "simulate": (["simulate", "--mu-bar", "1000", "--n", "16", "--strain", "1", "--output-every", "0.1"],
                 ["--seed", "1", "--lp-over-l", "5"]),
    "persistence": (["persistence", LINES], ["--max-mode", "8"]),
    "compare": (["compare", FRAMES, OTHER_FRAMES, "--shear-rate", "1", "--no-pdf"], ["--shear-rate", "2"]),
    "sweep": (["sweep", "--mu-bar-over-c", "1", "--lp-over-l", "2", "--seeds", "1", "--strain", "1", "--n", "16",
               "--workers", "0", "--no-figures"], ["--strain", "1.5"]),
    "batch": (["batch", MOVIE, "--frames", "0:3", "--shear-rate", "1", "--workers", "0", "--no-report",
               "--no-overlay"], ["--shear-rate", "2"]),
}


def good(command: str, out: Path, rerun: bool = False) -> list:
    argv, changed = GOOD[command]
    return [*argv, *(changed if rerun else []), "--out", out, "--quiet"]


@pytest.mark.parametrize("command", list(GOOD))
def test_out_is_an_existing_file(command, tmp_path):
    target = tmp_path / "results.txt"
    target.write_text("keep me\n")
    code, _, stderr = run_cli(good(command, target), cwd=tmp_path)
    one_line(stderr, "results.txt", "existing file")
    assert code == 2
    assert target.read_text() == "keep me\n"
    assert strays(tmp_path, {"results.txt"}) == []


@pytest.mark.parametrize("command", list(GOOD))
def test_out_below_a_file(command, tmp_path):
    (tmp_path / "file").write_text("x")
    code, _, stderr = run_cli(good(command, tmp_path / "file" / "out"), cwd=tmp_path)
    one_line(stderr, "file")
    assert code == 2
    assert strays(tmp_path, {"file"}) == []


@pytest.mark.parametrize("command", list(GOOD))
def test_out_where_nothing_can_be_made(command, tmp_path):
    # /proc refuses new entries even to root (chmod alone does not stop root)
    code, _, stderr = run_cli(good(command, Path("/proc/actintrack-no-such-dir/out")), cwd=tmp_path)
    one_line(stderr, "/proc/actintrack-no-such-dir", "folder")
    assert code == 2


# ----------------------------------------------------------------------------- small file systems

def _mount_tmpfs(path: Path, options: str) -> bool:
    if os.geteuid() != 0:
        return False
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    return done.returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MiB tmpfs (root and mount needed), unmounted afterwards."""
    mount = tmp_path / "disk"
    if not _mount_tmpfs(mount, "size=3m"):
        pytest.skip("needs root and a working `mount -t tmpfs` for a small file system")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.fixture
def read_only_disk(tmp_path):
    mount = tmp_path / "ro"
    if not _mount_tmpfs(mount, "ro,size=1m"):
        pytest.skip("needs root and a working `mount -t tmpfs` for a read-only file system")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(disk: Path) -> Path:
    """Fill the file system until a write fails: the next byte anyone writes has no room."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as handle:
        for block in (65536, 4096, 512, 1):  # smaller and smaller, to the last byte
            with contextlib.suppress(OSError):
                while handle.write(b"\0" * block):
                    pass
    return filler


@pytest.mark.parametrize("command", list(GOOD))
def test_out_on_a_read_only_file_system(command, read_only_disk, tmp_path):
    code, _, stderr = run_cli(good(command, read_only_disk / "out"), cwd=tmp_path)
    one_line(stderr, str(read_only_disk), "read-only")
    assert code == 2
    assert list(read_only_disk.iterdir()) == []


@pytest.mark.parametrize("command", list(GOOD))
def test_disk_full_leaves_the_earlier_outputs(command, small_disk, tmp_path):
    out = small_disk / "out"
    code, _, stderr = run_cli(good(command, out), cwd=tmp_path)
    assert code == 0, stderr
    before = snapshot(out)
    _fill(small_disk)
    code, _, stderr = run_cli(good(command, out, rerun=True), cwd=tmp_path)
    one_line(stderr, "space", "disk full")
    assert code == 2
    assert snapshot(out) == before, "the earlier outputs changed"
    assert strays(small_disk, {"out", "filler"}) == []


# ----------------------------------------------------------------------------- interrupted runs

# Runs long enough to be interrupted midway (several seconds), and how to tell they are midway:
# the staging folder exists (process, simulate, persistence, compare) or a task is being written.
LONG = {
    "process": ["process", MOVIE],
    "simulate": ["simulate", "--mu-bar", "1000", "--n", "64", "--strain", "60"],
    "persistence": ["persistence", MOVIE],
    "compare": ["compare", MOVIE, "--shear-rate", "1", "--seeds", "2"],
    "sweep": ["sweep", "--mu-bar-over-c", "1,3", "--lp-over-l", "2", "--seeds", "2", "--strain", "40", "--n", "48",
              "--workers", "0", "--no-figures"],
    "batch": ["batch", MOVIE, "--shear-rate", "1", "--workers", "0", "--no-report"],
}


# persistence and compare of a whole movie take 5-7 s per case here (interpreter, imports, the
# first frames): slow suite; process, simulate, sweep and batch stay in the default one.
_SLOW_LONG = {"persistence", "compare"}
LONG_PARAMS = [pytest.param(c, marks=pytest.mark.slow) if c in _SLOW_LONG else c for c in LONG]


def _midway(command: str, out: Path):
    if command in ("sweep", "batch"):
        return lambda: any((out / ".staging").glob("*"))
    return lambda: any(out.parent.glob(f".{out.name}.staging-*"))


def _earlier_outputs(command: str, out: Path, tmp_path: Path) -> None:
    """Outputs of an earlier, finished run in ``out`` (plus a file of the user's)."""
    code, _, stderr = run_cli(good(command, out), cwd=tmp_path)
    assert code == 0, stderr
    (out / "my_notes.txt").write_text("the user's own file\n")


_UNRAISABLE = """
import ctypes, sys
from actintrack import cli
from actintrack.errors import Terminated
cli._install_sigterm()
for exc in (Terminated(15), KeyboardInterrupt(), ValueError("a real fault")):
    def callback(exc=exc):
        raise exc
    ctypes.CFUNCTYPE(None)(callback)()
"""


def test_a_stop_raised_inside_a_ctypes_callback_prints_no_traceback(tmp_path):
    # SIGTERM during a numba compile arrives in llvmlite's object-cache
    # callback (ctypes), where Python cannot raise it and prints "Exception
    # ignored ... Traceback" (test_signal_midway_leaves_the_earlier_outputs
    # [simulate-SIGTERM] on a cold numba cache); the handler has recorded
    # the stop, so it is not printed. Other exceptions there still are.
    proc = subprocess.run([sys.executable, "-c", _UNRAISABLE], capture_output=True, text=True, cwd=tmp_path,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Terminated" not in proc.stderr and "KeyboardInterrupt" not in proc.stderr, proc.stderr
    assert "ValueError: a real fault" in proc.stderr, proc.stderr


@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
                         ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("command", LONG_PARAMS)
def test_signal_midway_leaves_the_earlier_outputs(command, sig, code, word, tmp_path):
    out = tmp_path / "out"
    _earlier_outputs(command, out, tmp_path)
    before = snapshot(out)
    proc = child([*LONG[command], "--out", out, "--quiet"], cwd=tmp_path)
    try:
        wait_for(_midway(command, out), proc)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    one_line(stderr.decode(), word)
    assert proc.returncode == code, (proc.returncode, stderr.decode())
    after = snapshot(out)
    if command in ("sweep", "batch"):
        # resumable in place: what was finished before is kept byte for byte, every published task
        # folder is complete, and the interrupted task's half-written folder (in .staging/, as a
        # killed run leaves it too) is never published and is removed by the next run
        assert {k: v for k, v in after.items() if k in before} == before
        results = out / ("tasks" if command == "sweep" else "movies")
        assert all((folder / "result.json").is_file() for folder in results.iterdir())
        code, _, stderr = run_cli(good(command, out, rerun=True), cwd=tmp_path)
        assert code == 0, stderr
        assert not any((out / ".staging").iterdir())
    else:
        assert after == before, "an interrupted run changed the earlier outputs"
    assert strays(tmp_path, {"out"}) == []


@pytest.mark.parametrize("command", LONG_PARAMS)
def test_second_run_on_the_same_out_refuses(command, tmp_path):
    out = tmp_path / "out"
    _earlier_outputs(command, out, tmp_path)
    before = snapshot(out)
    first = child([*LONG[command], "--out", out, "--quiet"], cwd=tmp_path)
    try:
        wait_for(_midway(command, out), first)
        code, _, stderr = run_cli(good(command, out, rerun=True), cwd=tmp_path)
        one_line(stderr, str(out), "another run", f"pid {first.pid}")
        assert code == 2
    finally:
        # The first run would finish; it is stopped with SIGKILL to keep the test short. (SIGTERM -> 143
        # is the signal test's; an in-process sweep answers it only between simulator chunks, which the
        # new Brownian scheme made long enough to exceed any short wait here.)
        first.kill()
        first.communicate(timeout=60)
    after = snapshot(out)
    assert {k: v for k, v in after.items() if k in before} == before
    # a killed run leaves only its lock file (the kernel released the flock) and its staging folder,
    # both taken over or removed by the next run
    assert all(name == "out.lock" or name.startswith(".out.staging-") for name in strays(tmp_path, {"out"}))


# ----------------------------------------------------------------------------- the atomic swap

def test_rerun_replaces_the_whole_set_and_keeps_other_files(tmp_path):
    """A rerun with fewer outputs leaves no stale file of the earlier run; other files stay."""
    out = tmp_path / "out"
    code, _, stderr = run_cli(["process", MOVIE, "--frames", "0:3", "--out", out, "--quiet"], cwd=tmp_path)
    assert code == 0, stderr
    assert (out / "c_buckle_overlay.mp4").exists() and (out / "c_buckle_observables.png").exists()
    (out / "other_movie_frames.csv").write_text("another movie's table\n")
    code, _, stderr = run_cli(["process", MOVIE, "--frames", "0:3", "--no-overlay", "--out", out, "--quiet"],
                              cwd=tmp_path)
    assert code == 0, stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "c_buckle_centerlines.csv", "c_buckle_frames.csv", "c_buckle_meta.json", "c_buckle_turns.csv",
        "other_movie_frames.csv"]
    assert (out / "other_movie_frames.csv").read_text() == "another movie's table\n"
    assert strays(tmp_path, {"out"}) == []


def test_interrupt_at_every_rename_leaves_old_or_new_never_a_mix(tmp_path, monkeypatch):
    """Ctrl-C at each file move of a rerun of process: the folder holds the old set or the new set.

    A run moves files into place with ``os.replace``/``os.rename``; the interrupt is raised at the
    k-th such call, for every k up to the run's last one. Moving outputs into the folder one file at
    a time fails this test (some k leaves new tables beside old ones).
    """
    out = tmp_path / "out"
    first = ["process", MOVIE, "--frames", "0:4", "--no-overlay", "--out", out, "--quiet"]
    rerun = ["process", MOVIE, "--frames", "0:3", "--no-overlay", "--out", out, "--quiet"]
    code, _, stderr = run_cli(first, cwd=tmp_path)
    assert code == 0, stderr
    old = snapshot(out)
    calls = {"n": 0, "at": None}
    real_replace, real_rename = os.replace, os.rename

    def counting(real):
        def move(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] == calls["at"]:
                raise KeyboardInterrupt
            return real(*args, **kwargs)
        return move

    monkeypatch.setattr(os, "replace", counting(real_replace))
    monkeypatch.setattr(os, "rename", counting(real_rename))
    # a clean rerun elsewhere: how many moves a run makes, and what the new set looks like
    code, _, stderr = run_cli(rerun[:-3] + ["--out", tmp_path / "fresh", "--quiet"], cwd=tmp_path)
    assert code == 0, stderr
    n_moves = calls["n"]
    new_names = sorted(snapshot(tmp_path / "fresh"))
    assert n_moves >= 5  # one per table and meta.json, and the swap
    seen = set()
    for k in range(1, n_moves + 1):
        calls.update(n=0, at=k)
        code, _, stderr = run_cli(rerun, cwd=tmp_path)
        now = snapshot(out)
        if code == 0:
            assert sorted(now) == new_names
            state = "new"
        else:
            assert code == 130
            one_line(stderr, "interrupted")
            # either untouched, or (an interrupt after the swap) the complete new set
            state = "old" if now == old else "new"
        if state == "new":
            assert sorted(now) == new_names
            assert all(now[name] != old[name] for name in ("c_buckle_frames.csv", "c_buckle_centerlines.csv",
                                                           "c_buckle_meta.json")), f"a mix at move {k}"
        seen.add(state)
        assert strays(tmp_path, {"out", "fresh"}) == [], f"left behind at move {k}"
        if state == "new":  # back to the old set for the next k
            calls.update(n=0, at=None)
            code, _, stderr = run_cli(first, cwd=tmp_path)
            assert code == 0, stderr
            old = snapshot(out)
    assert "old" in seen


def test_out_holding_the_working_directory_is_written_in_place(tmp_path):
    """``--out .``: the folder cannot be renamed under the shell; files are moved in, others kept."""
    (tmp_path / "c_buckle_overlay.mp4").write_bytes(b"stale overlay of an earlier run")
    (tmp_path / "mine.txt").write_text("keep\n")
    inode = os.stat(tmp_path).st_ino
    code, _, stderr = run_cli(["process", MOVIE, "--frames", "0:3", "--no-overlay", "--out", ".", "--quiet"],
                              cwd=tmp_path)
    assert code == 0, stderr
    assert os.stat(tmp_path).st_ino == inode, "the working directory was swapped away under the shell"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "c_buckle_centerlines.csv", "c_buckle_frames.csv", "c_buckle_meta.json", "c_buckle_turns.csv", "mine.txt"]
    assert (tmp_path / "mine.txt").read_text() == "keep\n"


def test_in_place_run_meets_the_same_lock(tmp_path):
    """``--out .`` from inside the folder and ``--out DIR`` from outside take one and the same lock."""
    from actintrack.outputs import OutputLock

    out = tmp_path / "out"
    out.mkdir()
    with OutputLock(tmp_path / "out.lock", out):  # as a run from outside holds it
        code, _, stderr = run_cli(["process", MOVIE, "--frames", "0:2", "--no-overlay", "--out", ".", "--quiet"],
                                  cwd=out)
    one_line(stderr, "another run", f"pid {os.getpid()}")
    assert code == 2
    assert list(out.iterdir()) == [] and strays(tmp_path, {"out"}) == []


def test_stale_lock_and_leftovers_of_a_killed_run_are_taken_over(tmp_path):
    """A lock file of a dead process does not block; a swap killed between its renames is repaired."""
    out = tmp_path / "out"
    code, _, stderr = run_cli(good("simulate", out), cwd=tmp_path)
    assert code == 0, stderr
    earlier = snapshot(out)
    # as SIGKILL between the two renames of a swap leaves it: no folder, the old one set aside,
    # a staging folder and the lock file (whose flock the system released with the process)
    os.rename(out, tmp_path / ".out.old-99999-deadbeef")
    (tmp_path / ".out.staging-99999-deadbeef").mkdir()
    (tmp_path / ".out.staging-99999-deadbeef" / "simulation_frames.csv").write_text("half written")
    (tmp_path / "out.lock").write_text("elsewhere 99999\n")
    code, _, stderr = run_cli(good("simulate", tmp_path / "elsewhere"), cwd=tmp_path)  # another folder: untouched
    assert code == 0, stderr
    assert (tmp_path / ".out.old-99999-deadbeef").is_dir()
    # the next run on out repairs the folder first, then swaps its own outputs in
    code, _, stderr = run_cli(good("simulate", out, rerun=True), cwd=tmp_path)
    assert code == 0, stderr
    assert strays(tmp_path, {"out", "elsewhere"}) == []
    now = snapshot(out)
    assert sorted(now) == sorted(earlier) and now["simulation_frames.csv"] != earlier["simulation_frames.csv"]


def test_a_run_that_fails_after_writing_keeps_the_earlier_outputs(tmp_path, monkeypatch):
    """An error late in a run (here: writing meta.json) discards everything the run staged."""
    from actintrack import tables

    out = tmp_path / "out"
    code, _, stderr = run_cli(good("process", out), cwd=tmp_path)
    assert code == 0, stderr
    before = snapshot(out)

    def failing(path, meta):
        raise OSError(28, "No space left on device")  # ENOSPC, without a file name

    monkeypatch.setattr(tables, "write_meta", failing)
    code, _, stderr = run_cli(good("process", out, rerun=True), cwd=tmp_path)
    one_line(stderr, str(out), "disk full")
    assert code == 2
    assert snapshot(out) == before
    assert strays(tmp_path, {"out"}) == []


# ----------------------------------------------------------------------------- the one place

def test_debug_shows_the_traceback_and_the_line(bad, tmp_path):
    code, _, stderr = run_cli(["--debug", "process", bad["random_tif"], "--out", tmp_path / "o"], cwd=tmp_path)
    assert code == 2
    assert "Traceback" in stderr
    assert stderr.strip().splitlines()[-1].startswith("actintrack process: error: ")
    code, _, stderr = run_cli(["process", bad["random_tif"], "--debug", "--out", tmp_path / "o"], cwd=tmp_path)
    assert code == 2 and "Traceback" in stderr


def test_unexpected_error_is_one_line_with_exit_70(tmp_path, monkeypatch):
    import actintrack.commands.theory as theory_command

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(theory_command, "run", broken)
    code, _, stderr = run_cli(["theory", "--c", "10"], cwd=tmp_path)
    one_line(stderr, "internal error", "ZeroDivisionError", "--debug")
    assert code == 70


def test_console_script_exit_codes_end_to_end(tmp_path):
    """Through a real interpreter: bad input 2, numerical failure 3, one line each, no traceback."""
    proc = child(["process", tmp_path / "nope.tif"], cwd=tmp_path)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2
    one_line(stderr.decode(), "nope.tif", "no such file")
    argv = [part for part in BAD[[i for i, *_ in BAD].index("simulate-blow-up")][1].split()]
    proc = child([*argv, "--out", tmp_path / "o", "--quiet"], cwd=tmp_path)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 3
    one_line(stderr.decode(), "smaller dt")
    assert strays(tmp_path, set()) == []


def test_interrupt_inside_exec_of_a_string_still_exits_130(tmp_path):
    """CPython flags an interrupt that escapes ``exec(string)`` (dataclasses do that on import) and
    kills itself with SIGINT at exit, even when the interrupt was handled: exit -2, not 130. Seen in
    the sweep's SIGINT case about one run in eight; here made certain."""
    code = ("import actintrack.commands.theory as t, actintrack.cli as c\n"
            "t.run = lambda args: exec('raise KeyboardInterrupt')\n"
            "raise SystemExit(c.main(['theory']))\n")
    # run as `python -m` runs actintrack (with -c or a script, SystemExit exits before the check)
    (tmp_path / "interrupt_in_exec.py").write_text(code)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(REPO), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-m", "interrupt_in_exec"], cwd=tmp_path, env=env, capture_output=True,
                          timeout=60)
    one_line(done.stderr.decode(), "interrupted")
    assert done.returncode == 130


def test_a_signal_right_after_the_staging_folder_is_made_leaves_nothing(tmp_path, monkeypatch):
    """The window the SIGINT cases hit now and then: the staging folder exists, the run has no handle yet."""
    from actintrack import outputs

    out = tmp_path / "out"
    real_staging = outputs.Staging

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs, "Staging", interrupted)
    with pytest.raises(KeyboardInterrupt):
        outputs.begin_output(out, owns=lambda name: False)
    monkeypatch.setattr(outputs, "Staging", real_staging)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no staging folder, no lock file
    outputs.begin_output(out, owns=lambda name: False).abort()  # and the lock was released


def test_the_command_line_aborts_a_staging_folder_its_owner_never_cleaned(tmp_path):
    """``abort_all``: what a signal between ``begin_output`` and the caller's ``try`` would leave."""
    from actintrack import outputs

    staging = outputs.begin_output(tmp_path / "out", owns=lambda name: False)
    (staging.path / "half_written.csv").write_text("frame\n")
    outputs.abort_all()
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    outputs.begin_output(tmp_path / "out", owns=lambda name: False).abort()


def test_a_swallowed_signal_still_publishes_nothing(tmp_path, monkeypatch):
    # The command line's handlers raise and record the signal; an exception raised inside an
    # import can be swallowed (seen: `persistence` SIGTERMed as its staging folder appeared ran
    # on and exited 0 with new outputs, 1 run in 10). The commit refuses on the record alone.
    from actintrack import outputs
    from actintrack.errors import Terminated

    out = tmp_path / "out"
    out.mkdir()
    (out / "a.csv").write_text("old\n")
    monkeypatch.setattr(outputs, "stop_requested", None)
    with pytest.raises(Terminated):
        with outputs.staged_output(out, owns=lambda name: name == "a.csv") as staging:
            (staging.path / "a.csv").write_text("new\n")
            outputs.note_stop(signal.SIGTERM)  # the handler's record; its exception went missing
    assert (out / "a.csv").read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    monkeypatch.setattr(outputs, "stop_requested", signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        outputs.raise_if_stopped()
