"""``actintrack import-rois``: an ImageJ ROI set edited in Fiji back as corrections."""

from __future__ import annotations

import json
from pathlib import Path

NAME = "import-rois"
HELP = "read an ImageJ ROI set edited in Fiji back as corrections of a process folder, and apply them"
DESCRIPTION = (
    "Compare ROIS.zip (from `actintrack export-rois`, edited in Fiji's ROI Manager) with the centrelines "
    "of RESULTS_DIR: moved ROIs become `move`, deleted ones `delete`, new ones (frame from their position, "
    "filament from a name fil<k>, else 0) `move`. The rows are appended to <stem>_corrections.csv and "
    "applied: the corrected frames' observables, mubar and the turns are recomputed (the automatic tables "
    "are kept as *_uncorrected.csv)."
)
ORDER = 81


def add_arguments(parser) -> None:
    parser.add_argument("rois", type=Path, metavar="ROIS.zip", help="the edited ROI set (or one .roi file)")
    parser.add_argument("results", type=Path, metavar="RESULTS_DIR", help="the process output folder it came from")
    parser.add_argument("--corrections", type=Path, default=None, metavar="FILE",
                        help="corrections file to write (default: RESULTS_DIR/<stem>_corrections.csv)")
    parser.add_argument("--no-apply", action="store_true", help="only write the corrections file")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")


def run(args) -> int:
    from ..corrections import apply_corrections, load_results
    from ..roi import import_rois

    results = load_results(args.results)
    found = import_rois(args.rois, results, corrections=args.corrections)
    target = args.corrections if args.corrections is not None else results.corrections_file
    applied = None
    if not args.no_apply and len(found):
        applied = apply_corrections(results.path("meta"), target).meta["corrections"]["frames_corrected_by_hand"]
    counts = {str(k): int(v) for k, v in found["action"].value_counts().items()}
    if args.json:
        print(json.dumps({"corrections": str(target), "found": counts, "frames_corrected_by_hand": applied}))
    elif not len(found):
        print(f"{args.rois}: no edits found (nothing written)")
    else:
        print(f"{args.rois}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
              + f" -> {target}" + ("" if applied is None else f"; applied ({len(applied)} frames corrected by hand)"))
    return 0
