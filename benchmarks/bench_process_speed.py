"""Speed and memory of ``actintrack process`` (issue 3).

Speed: on a rendered movie of 512 x 512 16-bit frames with one filament (a
10 um filament C-buckling while it tumbles, peak SNR 10), the wall time of
the whole :func:`actintrack.process.process_movie` (reading, segmentation,
centreline, refinement, tracking, observables, tables, meta.json with the
file's checksum, and the overlay video and figure) is compared with the bare
ImageJ-like chain ``cv2.GaussianBlur -> skimage threshold_otsu ->
remove_small_objects -> skeletonize`` run on the same frames (already in
memory) in the same run. Each is timed ``--repeats`` times, interleaved, and
the fastest run counts (the machine is shared: the minimum is the least
disturbed). ``process_movie`` hashes the input beside the detection pass,
draws the overlay during that pass and encodes it in another thread; with
four or more CPUs it also reads and segments the next frame in a background
thread (``pipeline=None``, the default; on fewer CPUs that thread was
measured to slow the run down). Both settings are timed: the default and
the other one (``pipeline=True`` on two CPUs). The CPU time of
all threads (``time.process_time``) is printed beside each wall time: it is
less disturbed by other jobs on a loaded machine, and its excess over the
wall time shows how much of the work ran in parallel.
Target: process / chain <= 2 (wall time).

Fixed and per-frame cost (``--marginal-frames M``, off by default): the
chain and the two runs of ``process_movie`` are timed on a movie of ``M``
frames too, in the same interleaved repeats, and the difference
between the two movie lengths gives each run's cost per additional frame
and its fixed cost (the observables figure, the tables' files, meta.json,
opening the movie and the writers). The ratio of the per-frame costs is
what a long movie approaches; the target above is read at ``--frames``.

Memory: ``process_movie`` runs in a fresh subprocess on movies of 100 and
1000 frames; its peak resident set size is printed next to that of a
subprocess that only imports the package and reads one frame. The peak is
the subprocess's own (``VmHWM`` of /proc/self/status): on Linux
``ru_maxrss`` of a child starts at its parent's resident size when it is
forked, so with this benchmark's parent (the speed movie's frames in
memory, several runs done) it reported the parent's size, not the child's;
it is printed beside, in brackets. Target: flat with movie length, 1000
frames within 400 MB.

Run: ``python benchmarks/bench_process_speed.py [--frames 100] [--memory-frames 100 1000] [--marginal-frames 300]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from actintrack import synthetic  # noqa: E402
from actintrack.io import read_movie  # noqa: E402
from actintrack.process import available_cpus, process_movie, resolve_pipeline  # noqa: E402
from actintrack.render import RenderParams, image_center_um, photons_per_um_for_snr, render_movie  # noqa: E402

SHAPE = (512, 512)


def make_movie(path: Path, n_frames: int) -> Path:
    base = RenderParams(shape=SHAPE)
    params = RenderParams(shape=SHAPE, photons_per_um=photons_per_um_for_snr(10.0, base), seed=3)
    seq = synthetic.c_buckle_sequence(10.0, n_frames=n_frames, frame_interval_s=0.05,
                                      center_um=image_center_um(params))
    render_movie(seq, params, path)
    return path


def bare_chain(frames) -> None:
    from skimage.filters import threshold_otsu
    from skimage.morphology import remove_small_objects, skeletonize

    for frame in frames:
        blurred = cv2.GaussianBlur(frame.astype(np.float32), (0, 0), 1.0)
        mask = blurred > threshold_otsu(blurred)
        try:
            mask = remove_small_objects(mask, max_size=19)  # scikit-image >= 0.26: removes <= 19 px
        except TypeError:
            mask = remove_small_objects(mask, min_size=20)
        skeletonize(mask)


def timed(fn) -> tuple[float, float, object]:
    """Wall time, CPU time of the whole process (every thread) and the result of ``fn()``."""
    t0, c0 = time.perf_counter(), time.process_time()
    value = fn()
    return time.perf_counter() - t0, time.process_time() - c0, value


_MEMORY_SCRIPT = """
import json, resource, sys
sys.path.insert(0, {repo!r})
mode, path, out = sys.argv[1:4]
if mode == "process":
    from actintrack.process import process_movie
    process_movie(path, out=out, quiet=True)
else:
    import actintrack.process, actintrack.overlay, matplotlib.figure  # what a run imports
    from actintrack.io import read_movie
    with read_movie(path) as movie:
        movie[0]
hwm = None
try:
    with open("/proc/self/status") as status:
        hwm = next(int(line.split()[1]) / 1024 for line in status if line.startswith("VmHWM"))
except (OSError, StopIteration):
    pass
print(json.dumps({{"maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "hwm_mb": hwm}}))
"""


def peak_rss_mb(mode: str, movie: Path, out: Path) -> tuple[float, float]:
    """The subprocess's own peak resident size (VmHWM; ru_maxrss where /proc is missing) and its ru_maxrss, MB."""
    script = _MEMORY_SCRIPT.format(repo=str(REPO))
    done = subprocess.run([sys.executable, "-c", script, mode, str(movie), str(out)], check=True,
                          capture_output=True, text=True)
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    own = figures["hwm_mb"] if figures["hwm_mb"] is not None else figures["maxrss_mb"]
    return own, figures["maxrss_mb"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="frames in the speed movie")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--memory-frames", type=int, nargs="*", default=[100, 1000])
    ap.add_argument("--marginal-frames", type=int, default=0,
                    help="also time a movie of this many frames: fixed and per-frame cost (0: off)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_speed_") as tmp:
        tmp = Path(tmp)
        movie = make_movie(tmp / "speed.tif", args.frames)
        with read_movie(movie) as m:
            frames = [m[i] for i in range(len(m))]
        n = len(frames)
        default_pipeline = resolve_pipeline(None)
        # Interleaved repeats, so a burst of load from elsewhere hits all of them alike.
        runs = {
            "chain": lambda: bare_chain(frames),
            "full": lambda: process_movie(movie, out=tmp / "out", quiet=True),
            "bare": lambda: process_movie(movie, out=tmp / "out2", quiet=True, overlay=False),
            "other": lambda: process_movie(movie, out=tmp / "out3", quiet=True, pipeline=not default_pipeline),
        }
        if args.marginal_frames:
            m_count = args.marginal_frames
            if m_count == n:
                raise SystemExit(f"--marginal-frames {m_count}: must differ from --frames")
            long_movie = make_movie(tmp / "marginal.tif", m_count)
            with read_movie(long_movie) as m:
                long_frames = [m[i] for i in range(len(m))]
            # timed in the same interleaved loop: the machine's speed drifts between loops
            runs.update({
                "chain_long": lambda: bare_chain(long_frames),
                "full_long": lambda: process_movie(long_movie, out=tmp / "out4", quiet=True),
                "bare_long": lambda: process_movie(long_movie, out=tmp / "out5", quiet=True, overlay=False),
            })
        wall = {k: float("inf") for k in runs}
        cpu = {k: float("inf") for k in runs}
        result = bare_result = None
        for _ in range(args.repeats):
            for name, fn in runs.items():
                w, c, value = timed(fn)
                wall[name], cpu[name] = min(wall[name], w), min(cpu[name], c)
                if name == "full":
                    result = value
                elif name == "bare":
                    bare_result = value
        print(f"speed, {n} frames of {SHAPE[0]} x {SHAPE[1]} uint16, one 10 um filament "
              f"(best of {args.repeats}; wall time, and CPU time of all threads):")

        def line(label, name, note=""):
            ratio = f"   ratio {wall[name] / wall['chain']:.2f}" if name != "chain" else " " * 14
            print(f"  {label:52s} {1e3 * wall[name] / n:6.1f} ms/frame{ratio}   "
                  f"(CPU {1e3 * cpu[name] / n:5.1f} ms/frame){note}")

        line("bare chain (blur, Otsu, small objects, skeletonize):", "chain")
        line("process_movie, all outputs:", "full")
        line("process_movie without overlay video and figure:", "bare")
        line(f"process_movie, all outputs, pipeline={not default_pipeline}:", "other",
             f"   (the default here is pipeline={default_pipeline}, {available_cpus()} CPUs)")
        for label, res in (("full run", result), ("run without overlay and figure", bare_result)):
            print(f"  stages of the last {label} (ms/frame): " + ", ".join(
                f"{k} {1e3 * v / n:.1f}" for k, v in res.meta["seconds"].items()))
        ov = result.meta.get("overlay") or {}
        print(f"  overlay: crop {ov.get('crop_rc')} (of {SHAPE[0]} x {SHAPE[1]}), scale {ov.get('scale')}, "
              f"every {ov.get('frame_stride')} frame(s), {ov.get('format')}, drawn {ov.get('drawn')}")
        ok = (result.frames["status"] == "ok").mean()
        print(f"  frames ok: {100 * ok:.0f} %")

        if args.marginal_frames:
            long_wall = {k: wall[k + "_long"] for k in ("chain", "full", "bare")}
            per = {k: (long_wall[k] - wall[k]) / (m_count - n) for k in long_wall}
            fixed = {k: wall[k] - n * per[k] for k in long_wall}
            print(f"fixed and per-frame cost, from {n} and {m_count} frames (best of {args.repeats}):")
            for label, name in (("bare chain:", "chain"), ("process_movie, all outputs:", "full"),
                                ("process_movie without overlay video and figure:", "bare")):
                text = f"  {label:52s} {1e3 * per[name]:6.1f} ms/frame + {fixed[name]:6.3f} s fixed"
                if name != "chain":
                    text += (f"   per-frame ratio {per[name] / per['chain']:.2f}"
                             f"   (ratio at {m_count} frames {long_wall[name] / long_wall['chain']:.2f})")
                print(text)

        if args.memory_frames:
            print("peak resident memory of a subprocess (its own VmHWM; [ru_maxrss, which includes the "
                  "parent's size at the fork]):")
            first = None
            for count in args.memory_frames:
                path = make_movie(tmp / f"mem_{count}.tif", count)
                if first is None:
                    first = path
                    own, maxrss = peak_rss_mb("baseline", path, tmp / "m0")
                    print(f"  import + read one frame:  {own:7.0f} MB   [{maxrss:.0f} MB]")
                t0 = time.perf_counter()
                own, maxrss = peak_rss_mb("process", path, tmp / f"m{count}")
                print(f"  process {count:5d} frames:     {own:7.0f} MB   [{maxrss:.0f} MB]   "
                      f"({time.perf_counter() - t0:.0f} s, movie {path.stat().st_size / 2**20:.0f} MB on disk)")
                path.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
