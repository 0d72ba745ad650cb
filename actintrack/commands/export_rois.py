"""``actintrack export-rois``: a ``process`` folder's centrelines as an ImageJ / Fiji ROI set."""

from __future__ import annotations

import json
from pathlib import Path

NAME = "export-rois"
HELP = "write a process folder's centrelines as an ImageJ ROI set (.zip of polylines) for Fiji's ROI Manager"
DESCRIPTION = (
    "Write the ok centrelines of RESULTS_DIR (a `process` output folder) as <stem>_rois.zip in --out: one "
    "sub-pixel polyline ROI per frame and filament, in the movie's pixels, on its frame, named "
    "f<frame>-fil<filament>. Open the movie in Fiji, then the zip in the ROI Manager; after editing, "
    "`actintrack import-rois` reads the set back as corrections."
)
ORDER = 80


def add_arguments(parser) -> None:
    parser.add_argument("results", type=Path, metavar="RESULTS_DIR", help="a process output folder (or its meta.json)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="folder for the ROI set (default: RESULTS_DIR)")
    parser.add_argument("--filament", type=int, action="append", default=None, metavar="K",
                        help="only filament K (repeat for several; default: all)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")


def run(args) -> int:
    from ..corrections import load_results
    from ..roi import export_rois, rois_of

    results = load_results(args.results)
    out = args.out if args.out is not None else results.folder
    path = export_rois(results, out, filaments=args.filament)
    n = len(rois_of(results, args.filament))
    if args.json:
        print(json.dumps({"rois": str(path), "n_rois": n, "movie": str(results.movie_path)}))
    else:
        print(f"{path}: {n} polyline ROIs over {results.movie_path.name}")
    return 0
