"""Regime shares of a stored sweep's turns, reclassified with the current ``actintrack.turns``.

The issue's targets (non-local, N = 32, 3 seeds, 100 strain units): at
lp/L = 1, 2 and 5, at least 90 % of the turns at mubar/c = 100 tumble, 85 %
at 600 C, 90 % at 1e4 U or S. The sweep must have stored its centrelines::

    actintrack sweep --mu-bar-over-c 100,600,10000 --lp-over-l 0.5,1,2,5 --seeds 3 \\
        --strain 100 --n 32 --centerlines --workers 1 --no-figures --out /tmp/sweep [--seed 1]
    python benchmarks/bench_turn_shares.py /tmp/sweep

Prints per grid point: the complete turns, the share of the target regime
among the classified ones and among all complete ones, the counts, and the
partial turns (classified / all). A few minutes for the 36 runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pandas as pd  # noqa: E402

from actintrack.tables import read_table  # noqa: E402
from actintrack.turns import classify_turns  # noqa: E402

#: The regime expected at each mubar/c of the issue's grid.
TARGETS = {100.0: ("tumble",), 600.0: ("C",), 10000.0: ("U", "S")}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep", type=Path, help="output folder of actintrack sweep --centerlines")
    args = parser.parse_args(argv)
    rows = []
    for task in sorted((args.sweep / "tasks").iterdir()):
        frames_path = next(task.glob("*_frames.csv"), None)
        lines_path = next(task.glob("*_centerlines.csv"), None)
        if frames_path is None or lines_path is None:
            continue
        point = json.loads((task / "result.json").read_text())["params"]["point"]
        turns = classify_turns(read_table(frames_path), read_table(lines_path))
        rows += [{"mubar_over_c": point["mubar_over_c"], "lp_over_l": point["lp_over_l"], "regime": r.regime,
                  "complete": bool(r.complete)} for r in turns.itertuples()]
    table = pd.DataFrame(rows)
    out = []
    for (mbc, lp), group in table.groupby(["mubar_over_c", "lp_over_l"]):
        complete = group[group["complete"]]
        classified = complete[complete["regime"] != "unclassified"]
        target = TARGETS.get(float(mbc))
        hits = int(complete["regime"].isin(target).sum()) if target else 0
        partial = group[~group["complete"]]
        out.append({"mubar/c": mbc, "lp/L": lp, "complete": len(complete),
                    "target": "/".join(target) if target else "",
                    "share_of_classified": round(hits / len(classified), 3) if target and len(classified) else None,
                    "share_of_complete": round(hits / len(complete), 3) if target and len(complete) else None,
                    "counts": complete["regime"].value_counts().to_dict(),
                    "partial_classified": f"{int((partial['regime'] != 'unclassified').sum())}/{len(partial)}"})
    print(pd.DataFrame(out).to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
