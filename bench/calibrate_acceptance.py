"""Acceptance rules calibrated on photo-like generated pairs, checked on the shared real photos.

1. Generates ``--sets`` photo-like labelled splits: the demo's camera flown at the station's altitude with a
   full-frame sensor (``generate_demo(station=True)``: real Sentinel-2 ground, real Landsat-8 clouds, haze,
   band shift, tilt up to 40°, candidates one zoom level off the photo's), each query with its correct
   candidate, an adjacent one and distractors; one query per split has no correct candidate.
2. Runs every aligner of each ``--cascade`` on every candidate (nothing is accepted in a calibration run) and
   fits one calibrated rule per aligner label (``sift``, ``xfeat``, ``xfeat>sift`` …) on those candidates only.
3. Writes the rules (``--write``, the file ``[acceptance] rules`` names) and judges the shared real photos
   (``aims-real`` + ``aims-real-hard``: 7 correct candidates, 2 wrong) with them: generated-only, and
   leave-one-out (the rule refitted on the generated pairs plus the other real photos, judging the held-out one).

Stages skip finished work (``--out`` holds each run's logs and is resumed).

    python bench/calibrate_acceptance.py --out runs/calibration --write runs/calibration/rules.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _records(folder: Path) -> list[dict]:
    path = folder / "candidates.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def _judge_query(cands: list[dict], policy, order: list[str]) -> tuple[str, bool | None]:
    """(status, correct) of one query: the first label in cascade order with an accepted candidate decides,
    its best-scored accepted candidate is the placement."""
    for label in order:
        accepted = []
        for c in cands:
            if c.get("aligner") != label or c.get("evidence") is None or c.get("correct") is None:
                continue
            if str(c.get("reason", "")).startswith("physically impossible"):
                continue
            ok, _, score = policy.rule(label).judge(c["evidence"])
            if ok:
                accepted.append((score, c))
        if accepted:
            best = max(accepted, key=lambda t: t[0])[1]
            return "localized", bool(best["correct"])
    return "not_localized", None


def main() -> None:
    from geoloc.astronaut.calibrate import calibrate_candidates
    from geoloc.astronaut.dataset import load_dataset
    from geoloc.astronaut.pipeline import run_calibration
    from geoloc.astronaut.protocol import load_protocol
    from geoloc.astronaut.specs import Dataset
    from geoloc.config.cascade import parse_chain
    from geoloc.demo.astronaut import STATION_SPECS, ensure_demo
    from geoloc.errors import InputError
    from geoloc.localization.acceptance import FixedRule
    from geoloc.localization.cascade import AlignerChain
    from geoloc.run.loop import RunOptions
    from geoloc.sampledata import shared_data_dir

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="working folder (resumed)")
    ap.add_argument("--cascades", default="sift+xfeat>sift", help="comma-separated cascades to calibrate")
    ap.add_argument("--sets", type=int, default=2)
    ap.add_argument("--queries", type=int, default=len(STATION_SPECS))
    ap.add_argument("--candidates", type=int, default=4)
    ap.add_argument("--write", default=None, help="write the fitted rules to this JSON file")
    args = ap.parse_args()

    out = Path(args.out)
    protocol = load_protocol("earthmatch-aims")
    protocol = protocol.replace(acceptance=protocol.acceptance.replace(rules=""))
    splits = [
        ensure_demo(
            out / "data" / f"cal{k}",
            n_queries=args.queries,
            n_candidates=args.candidates,
            seed=1000 + k,
            prefix=f"cal{k}",
            station=True,
        )
        for k in range(args.sets)
    ]
    queries = tuple(q for s in splits for q in load_dataset(s).queries)
    generated = Dataset(out / "data", "earthmatch", queries)
    shared = shared_data_dir()
    real_sets = [shared / s for s in ("aims-real", "aims-real-hard")] if shared else []

    gen_records, real_records, orders = [], [], []
    for spec in args.cascades.split(","):
        aligner = AlignerChain.from_spec(spec, protocol.aligners, mode=protocol.cascade)
        tag = spec.replace(">", "G").replace("+", "P")
        run_calibration(generated, aligner, protocol, out / f"generated-{tag}", options=RunOptions(resume=True))
        gen_records += _records(out / f"generated-{tag}")
        labels, prev = [], None
        for name, guided in parse_chain(spec):
            prev = f"{prev}>{name}" if guided and prev else name
            labels.append(prev)
        orders.append(labels)
        for root in real_sets:  # the real photos' evidence, for the judging below (never fitted on together)
            try:
                run_calibration(
                    load_dataset(root),
                    aligner,
                    protocol,
                    out / f"real-{root.name}-{tag}",
                    options=RunOptions(resume=True),
                )
            except InputError:  # a set alone may not hold both correct and wrong placements: only its logs count
                pass
            real_records += _records(out / f"real-{root.name}-{tag}")
    order = list(dict.fromkeys(label for labels in orders for label in labels))
    fallback = FixedRule.from_settings(protocol.acceptance)
    policy = calibrate_candidates(
        gen_records, fallback, "calibrated on photo-like generated pairs (bench/calibrate_acceptance.py)"
    )
    if args.write:
        Path(args.write).write_text(json.dumps(policy.to_dict(), indent=2) + "\n")

    by_query: dict[str, list[dict]] = {}
    for c in real_records:
        by_query.setdefault(c["query_id"], []).append(c)
    rows = {}
    for qid, cands in sorted(by_query.items()):
        truth = any(c.get("correct") for c in cands)
        status, correct = _judge_query(cands, policy, order)
        others = [c for q, cs in by_query.items() if q != qid for c in cs]
        loo = calibrate_candidates(gen_records + others, fallback, "leave-one-out")
        loo_status, loo_correct = _judge_query(cands, loo, order)
        rows[qid] = {
            "has_correct_candidate": truth,
            "generated_rule": [status, correct],
            "leave_one_out": [loo_status, loo_correct],
        }

    def tally(key):
        loc = [r[key] for r in rows.values()]
        return {
            "localized_correct": sum(s == "localized" and c for s, c in loc),
            "wrong_accepted": sum(s == "localized" and not c for s, c in loc),
            "not_localized": sum(s != "localized" for s, _ in loc),
        }

    ops = {k: r.operating_point for k, r in policy.rules.items()}
    print(
        json.dumps(
            {
                "cascades": args.cascades.split(","),
                "order": order,
                "generated": {"queries": len(queries), "candidates": len(gen_records)},
                "operating_points": ops,
                "real_photos": rows,
                "generated_rule": tally("generated_rule"),
                "leave_one_out": tally("leave_one_out"),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
