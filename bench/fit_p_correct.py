"""Fit the astronaut pipeline's ``p_correct`` model on real photos, and report it leave-one-photo-out.

    python bench/fit_p_correct.py [--data DIR] [--out out/p-correct] [--write geoloc/data/astronaut_p_correct.json]

1. **Pairs.** Every real photo of every EarthMatch set in ``--data`` with its own candidates (positives: the
   correct ones; negatives: the wrong retrievals), and each photo with every distinct tile of the *other*
   photos, or ``--cross`` of them (real negatives of every kind of ground). A cross pair's candidate lies
   anywhere on Earth, so its photo's nadir point is dropped for it: its geographic evidence would be trivially
   damning, and the pair is there to teach the pixels. Every aligner of the preset's cascade registers every
   pair (a calibration run: nothing is accepted), so the evidence is the pipeline's own. The runs resume from
   ``--out``.
2. **Model.** One logistic regression (L2, standardized inputs) of "this placement is correct" on the evidence
   named by ``--features`` (:data:`geoloc.localization.acceptance.CLASSIFIER_INPUTS`), over the placements of
   every aligner of the cascade (they are all sparse: a wrong placement of one is as rare as of another, and a
   rule per aligner would have almost no wrong placement of sift to learn from). Identical evidence of one photo
   (a tile retrieved twice) counts once. The cross pairs outnumber the photos' own wrong candidates, so the
   intercept is corrected to the base rate of correct placements among the photos' own candidates (the prior
   correction of a case–control sample). A placement is accepted when its probability reaches ``--precision``;
   each photo keeps its most probable accepted placement, the first aligner of the cascade with one deciding.
3. **Leave one photo out.** For each photo the model is refitted without any pair that involves it (neither its
   own candidates nor its candidates paired with other photos) and judges the held-out photo's own candidates.
   The JSON printed has per photo the outcome, the probabilities' calibration (Brier score, reliability bins)
   and the risk–coverage table of the held-out probabilities.
4. ``--write``: the model fitted on every pair, as the acceptance rules a preset's ``[acceptance] rules`` names.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from real_photos import real_sets  # noqa: E402

DEFAULT_FEATURES = (
    "log_inliers",
    "inlier_ratio",
    "spread",
    "log_stability",
    "structure",
    "inlier_growth",
    "area_excess",
    "look_tilt_gap_deg",
    "log_agreement",
)
CROSS_SUFFIX = "~cross"


def build_pairs(sets: list[Path], n_cross: int, seed: int):
    """(own dataset, cross dataset, origin): ``origin[(cross query id, rank)]`` is the photo the cross candidate
    belongs to."""
    from geoloc.astronaut.dataset import load_dataset
    from geoloc.astronaut.specs import Dataset

    queries = [q for s in sets for q in load_dataset(s).queries]
    rng = random.Random(seed)
    cross, origin = [], {}
    for q in queries:
        pool = [(o.query_id, c) for o in queries if o.query_id != q.query_id for c in o.candidates]
        seen, picked = set(), []
        for owner, c in rng.sample(pool, len(pool)):
            key = c.name.surround_tile if c.name is not None else c.path
            if key in seen:
                continue
            seen.add(key)
            picked.append((owner, c))
            if n_cross and len(picked) == n_cross:
                break
        cands = tuple(dataclasses.replace(c, rank=i) for i, (_, c) in enumerate(picked))
        cid = q.query_id + CROSS_SUFFIX
        origin.update({(cid, i): owner for i, (owner, _) in enumerate(picked)})
        cross.append(
            dataclasses.replace(q, query_id=cid, candidates=cands, metadata=dataclasses.replace(q.metadata, nadir=None))
        )
    root = sets[0].parent
    return Dataset(root, "earthmatch", tuple(queries)), Dataset(root / "cross", "earthmatch", tuple(cross)), origin


def calibration_records(dataset, protocol, out: Path) -> list[dict]:
    from geoloc.astronaut.pipeline import run_calibration
    from geoloc.errors import InputError
    from geoloc.localization.cascade import AlignerChain
    from geoloc.run.loop import RunOptions

    aligner = AlignerChain.from_spec(protocol.aligner, protocol.aligners, "auto", protocol.cascade)
    try:
        run_calibration(dataset, aligner, protocol, out, options=RunOptions(resume=(out / "run.json").is_file()))
    except InputError as exc:  # the per-aligner fit of the calibration run itself is not needed here
        print(f"note: {exc.one_line()}", file=sys.stderr)
    path = out / "candidates.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def samples(records: list[dict], origin: dict) -> list[dict]:
    """Judged candidates: their photo, the photo their candidate belongs to, aligner, evidence and label; one per
    photo, aligner and evidence."""
    out, seen = [], set()
    for c in records:
        if c.get("evidence") is None or c.get("correct") is None:
            continue
        if str(c.get("reason", "")).startswith("physically impossible"):
            continue
        photo = c["query_id"].removesuffix(CROSS_SUFFIX)
        owner = origin.get((c["query_id"], c["rank"]), photo)
        own = not c["query_id"].endswith(CROSS_SUFFIX)
        key = (c["query_id"], c["aligner"], json.dumps(c["evidence"], sort_keys=True))
        if key in seen:
            continue
        seen.add(key)
        out.append({**c, "photo": photo, "owner": owner, "own": own})
    return out


def fit(pool: list[dict], features, precision: float, order: list[str]) -> dict:
    """The one rule fitted on ``pool``, for every aligner label of ``order``."""
    from geoloc.localization.acceptance import fit_rule

    own = [s["correct"] for s in pool if s["own"]]
    rule = fit_rule(
        [s["evidence"] for s in pool],
        [s["correct"] for s in pool],
        features=features,
        threshold=precision,
        base_rate=sum(own) / len(own),
    )
    return {label: rule for label in order}


def decide(cands: list[dict], rules: dict, order: list[str]) -> tuple[str, float | None, dict | None]:
    """The pipeline's decision on one photo's own candidates: the first aligner of ``order`` with an accepted
    placement decides, with its most probable one."""
    from geoloc.localization.record import Status

    best_any = None
    for label in order:
        rule = rules.get(label)
        if rule is None:
            continue
        scored = [(rule.probability(c["evidence"]), c) for c in cands if c["aligner"] == label]
        for p, c in scored:
            if best_any is None or p > best_any[0]:
                best_any = (p, c)
        accepted = [(p, c) for p, c in scored if p >= rule.threshold]
        if accepted:
            p, c = max(accepted, key=lambda t: t[0])
            return Status.LOCALIZED, p, c
    return Status.NOT_LOCALIZED, (best_any[0] if best_any else None), (best_any[1] if best_any else None)


def reliability(ps: list[float], ys: list[bool], bins=(0.0, 0.1, 0.5, 0.9, 0.99, 1.0001)) -> dict:
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = [(p, y) for p, y in zip(ps, ys) if lo <= p < hi]
        if sel:
            rows.append(
                {
                    "p_range": [lo, min(hi, 1.0)],
                    "n": len(sel),
                    "mean_p": round(sum(p for p, _ in sel) / len(sel), 4),
                    "fraction_correct": round(sum(y for _, y in sel) / len(sel), 4),
                }
            )
    brier = sum((p - y) ** 2 for p, y in zip(ps, ys)) / max(1, len(ps))
    return {"brier": round(brier, 4), "bins": rows}


def main() -> None:
    from geoloc.astronaut.protocol import load_protocol
    from geoloc.config.cascade import parse_chain
    from geoloc.localization.acceptance import AcceptancePolicy, FixedRule
    from geoloc.localization.record import Status
    from geoloc.sampledata import shared_data_dir

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("out/p-correct"))
    ap.add_argument("--protocol", default="earthmatch-aims")
    ap.add_argument(
        "--cross", type=int, default=0, help="other photos' distinct tiles paired with each photo (0: every one)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--precision", type=float, default=0.99, help="accept a placement at this p_correct")
    ap.add_argument("--features", default=",".join(DEFAULT_FEATURES))
    ap.add_argument("--write", type=Path, default=None)
    args = ap.parse_args()
    data = args.data or shared_data_dir()
    if data is None:
        raise SystemExit("error: no real data folder (give --data, or place the shared data beside the project)")
    features = tuple(f for f in args.features.split(",") if f)
    protocol = load_protocol(args.protocol)
    protocol = dataclasses.replace(protocol, acceptance=dataclasses.replace(protocol.acceptance, rules=""))
    order = [name if not guided else None for name, guided in parse_chain(protocol.aligner)]
    order = [o for o in order if o]
    own, cross, origin = build_pairs(real_sets(Path(data)), args.cross, args.seed)
    pool = samples(calibration_records(own, protocol, args.out / "own"), origin)
    pool += samples(calibration_records(cross, protocol, args.out / "cross"), origin)

    photos = sorted({s["photo"] for s in pool if s["own"]} | {q.query_id for q in own.queries})
    per_photo, held_p, held_y = {}, [], []
    for photo in photos:
        train = [s for s in pool if s["photo"] != photo and s["owner"] != photo]
        rules = fit(train, features, args.precision, order)
        mine = [s for s in pool if s["photo"] == photo and s["own"]]
        for s in mine:
            rule = rules.get(s["aligner"])
            if rule is not None:
                held_p.append(rule.probability(s["evidence"]))
                held_y.append(bool(s["correct"]))
        spec = next(q for q in own.queries if q.query_id == photo)
        localizable = any(c.get("nominal_contains_centre") for c in mine) or _localizable(spec)
        status, p, c = decide(mine, rules, order)
        result = (
            ("correct" if c["correct"] else "wrong")
            if status == Status.LOCALIZED
            else ("missed" if localizable else "nothing_to_find")
        )
        per_photo[photo] = {"outcome": result, "p_correct": None if p is None else round(p, 4)}
        if c is not None:
            per_photo[photo].update(aligner=c["aligner"], rank=c["rank"], inliers=c["inliers"])
    counts = {k: sum(1 for v in per_photo.values() if v["outcome"] == k) for k in ("correct", "wrong", "missed")}
    counts["nothing_to_find"] = sum(1 for v in per_photo.values() if v["outcome"] == "nothing_to_find")
    order_p = sorted(zip(held_p, held_y), key=lambda t: -t[0])
    curve = []
    for k in (1, 2, 5, 10, 20, 50, 100, 200, len(order_p)):
        if 0 < k <= len(order_p):
            top = order_p[:k]
            curve.append({"coverage": round(k / len(order_p), 4), "p_min": round(top[-1][0], 4), "error": _err(top)})
    full = fit(pool, features, args.precision, order)
    report = {
        "pairs": {
            "own": sum(s["own"] for s in pool),
            "own_correct": sum(s["own"] and s["correct"] for s in pool),
            "cross": sum(not s["own"] for s in pool),
            "cross_correct": sum((not s["own"]) and s["correct"] for s in pool),
        },
        "features": list(features),
        "precision": args.precision,
        "leave_one_photo_out": {**counts, "photos": len(per_photo), "per_photo": per_photo},
        "held_out_candidates": {"n": len(held_p), **reliability(held_p, held_y), "risk_coverage": curve},
        "weights": dict(zip(features, [round(float(w), 3) for w in full[order[0]].weights])),
        "bias": round(float(full[order[0]].bias), 3),
    }
    if args.write is not None:
        policy = AcceptancePolicy(
            FixedRule.from_settings(protocol.acceptance),
            full,
            f"p_correct fitted by bench/fit_p_correct.py on {len(photos)} real photos",
        )
        args.write.write_text(json.dumps(policy.to_dict(), indent=1) + "\n")
    print(json.dumps(report, indent=1))


def _err(top) -> float:
    return round(sum(1 for _, y in top if not y) / len(top), 4)


def _localizable(spec) -> bool:
    from geoloc.astronaut.dataset import footprint_contains, nominal_footprint

    return spec.center is not None and any(
        footprint_contains(nominal_footprint(c), spec.center) for c in spec.candidates
    )


if __name__ == "__main__":
    main()
