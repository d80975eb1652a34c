"""How far from upright can each aligner match? Inliers and corner error against the in-plane angle.

Pairs: real Sentinel-2 crops (geoloc.synthetic.make_pair) turned by 0…90°; an aligner tolerates an angle when
the homography's corner error stays below 3 px. The rotation search step of an aligner that is not rotation
invariant must be at most twice its tolerated angle (``rotation_step_deg`` in geoloc/aligners).

    python bench/rotation_tolerance.py --aligners xfeat,aliked-lg,disk-lg --size 384
Prints one JSON document.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from geoloc.aligners.registry import available
from geoloc.geometry.verify import estimate_homography
from geoloc.localization.cascade import AlignerChain
from geoloc.synthetic import PairCase, corner_error, make_pair


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aligners", default="xfeat,aliked-lg,disk-lg,xfeat-lg")
    ap.add_argument("--angles", default="0,10,15,20,25,30,35,40,45,60,90")
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--ranks", type=int, default=2, help="real windows per angle")
    args = ap.parse_args()
    angles = [float(a) for a in args.angles.split(",")]
    out = {"size": args.size, "ranks": args.ranks, "aligners": {}}
    for name in args.aligners.split(","):
        if not available(name):
            out["aligners"][name] = {"unavailable": available(name).reason}
            continue
        al = AlignerChain.from_spec(name).aligner
        rows = []
        for a in angles:
            ok, inl = 0, []
            for rank in range(args.ranks):
                pair = make_pair(PairCase(f"rot{a:g}", rotation_deg=a), args.size, rank=rank)
                c = al.align(pair.query, pair.reference, query_mask=pair.query_mask)
                m = estimate_homography(c.kpts_query, c.kpts_ref)
                err = corner_error(m.matrix, pair.H, pair.query_size)
                ok += int(m.ok and bool(np.all(err < 3.0)))
                inl.append(m.n_inliers)
            rows.append({"angle": a, "solved": ok, "of": args.ranks, "inliers": inl})
        tolerated = max([r["angle"] for r in rows if r["solved"] == r["of"]] + [0.0])
        out["aligners"][name] = {
            "rows": rows,
            "tolerated_deg": tolerated,
            "rotation_period_deg": al.rotation_period_deg,
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
