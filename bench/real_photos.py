"""The real-photo benchmark: every real AIMS set of the project's shared data, the astronaut default against the
EarthMatch protocol as published (``earthmatch-exact`` with SIFT-NN: 512 px, 4 iterations), side by side.

    python bench/real_photos.py [--data DIR] [--out DIR] [--protocols earthmatch-aims@2,earthmatch-exact:sift-nn]

Every folder of ``--data`` that holds EarthMatch query folders is one set (``aims-real``: one candidate each,
``aims-candidates``: EarthMatch's full protocol of 10). Prints one JSON document: per protocol, per photo its
outcome (``correct``: localized inside the success criterion; ``wrong``: localized elsewhere; ``missed``: a
correct candidate existed and none was accepted; ``nothing_to_find``: no correct candidate and none accepted),
the totals, success per AIMS subset over the localizable photos, seconds per photo and the wall time ratio of
each protocol to the last one named. ``NAME:ALIGNER`` runs preset NAME with another aligner, ``NAME@N`` runs N
photos at a time on threads (``geoloc astronaut --threads N``; default 1: one after the other, as EarthMatch's
``main.py`` does). Each run is resumed from its folder when its settings are unchanged (its seconds are then those
of the rest only: time fresh runs).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def real_sets(data: Path) -> list[Path]:
    """The folders of ``data`` laid out as EarthMatch datasets (one folder per query holding a photo)."""
    from geoloc.astronaut import layout

    found = []
    for d in sorted(p for p in data.iterdir() if p.is_dir()):
        queries = [q for q in d.iterdir() if q.is_dir()]
        if queries and any(layout.is_query_name(f.name) for f in queries[0].iterdir()):
            found.append(d)
    return found


def outcome(record: dict) -> str:
    """One photo's outcome (see the module docstring)."""
    from geoloc.localization.record import Status

    if record["status"] == Status.LOCALIZED:
        return "correct" if record.get("success") else "wrong"
    if record["status"] == Status.ERROR:
        return "error"
    return "missed" if record.get("localizable") else "nothing_to_find"


def summarize(records: list[dict], seconds: float) -> dict:
    outcomes = {r["query_id"]: outcome(r) for r in records}
    counts = {k: sum(1 for v in outcomes.values() if v == k) for k in ("correct", "wrong", "missed", "nothing_to_find")}
    # Localizable: a correct candidate exists (one that localized counts, though its unenlarged footprint may miss
    # the rounded centre).
    localizable = [r for r in records if outcomes[r["query_id"]] in ("correct", "missed") or r.get("localizable")]
    subsets: dict[str, list[int]] = {}
    for r in localizable:
        for tag in r.get("tags", ["all"]):
            hit = subsets.setdefault(tag, [0, 0])
            hit[0] += outcome(r) == "correct"
            hit[1] += 1
    return {
        "photos": len(records),
        **counts,
        "localizable": len(localizable),
        "success_localizable": round(counts["correct"] / max(1, len(localizable)), 4),
        "subsets": {k: {"correct": v[0], "of": v[1]} for k, v in sorted(subsets.items())},
        "wall_s": round(seconds, 2),
        "s_per_photo": round(seconds / max(1, len(records)), 3),
        "per_photo": {
            r["query_id"]: {
                "outcome": outcomes[r["query_id"]],
                "aligner": r.get("aligner"),
                "rank": r.get("rank"),
                "inliers": r.get("inliers"),
                "p_correct": r.get("p_correct"),
            }
            for r in records
        },
    }


def run_protocols(specs: list[str], sets: list[Path], out: Path) -> dict:
    """Every set with every protocol (``NAME`` or ``NAME:ALIGNER``), the protocols taking turns set by set, their
    order reversed from one set to the next, so that a machine whose load drifts weighs on all alike; seconds
    are those of this call."""
    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.astronaut.protocol import load_protocol
    from geoloc.localization.cascade import AlignerChain
    from geoloc.run.loop import RunOptions
    from geoloc.run.parallel import open_executor

    runs = {}
    for spec in specs:
        rest, _, threads = spec.partition("@")
        name, _, aligner_name = rest.partition(":")
        protocol = load_protocol(name)
        aligner = AlignerChain.from_spec(aligner_name or protocol.aligner, protocol.aligners, "auto", protocol.cascade)
        runs[spec] = (protocol, aligner, int(threads or 1), [], [0.0])
    for i, s in enumerate(sets):
        for spec in specs if i % 2 == 0 else specs[::-1]:
            protocol, aligner, threads, records, seconds = runs[spec]
            folder = out / spec.replace(":", "-").replace("@", "-threads-") / s.name
            t0 = time.perf_counter()
            with open_executor(threads=threads) as executor:
                res = run_astronaut(
                    s,
                    protocol,
                    out_dir=folder,
                    aligner=aligner,
                    options=RunOptions(resume=(folder / "run.json").is_file(), executor=executor),
                )
            seconds[0] += time.perf_counter() - t0
            records.extend(res.records)
    return {
        spec: {"threads": threads, **summarize(records, seconds[0])}
        for spec, (_, _, threads, records, seconds) in runs.items()
    }


def main() -> None:
    from geoloc.sampledata import shared_data_dir

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="default: the project's shared data folder")
    ap.add_argument("--out", type=Path, default=Path("out/bench-real"))
    ap.add_argument("--protocols", default="earthmatch-aims,earthmatch-exact:sift-nn")
    args = ap.parse_args()
    data = args.data or shared_data_dir()
    if data is None or not Path(data).is_dir():
        raise SystemExit("error: no real data folder (give --data, or place the shared data beside the project)")
    sets = real_sets(Path(data))
    names = [n for n in args.protocols.split(",") if n]
    report = {
        "sets": [s.name for s in sets],
        "threads": os.environ.get("OMP_NUM_THREADS", "all"),
        "cpus": os.cpu_count(),
        "protocols": run_protocols(names, sets, args.out),
    }
    ref = report["protocols"][names[-1]]["wall_s"]
    for n in names:
        report["protocols"][n]["wall_ratio"] = round(report["protocols"][n]["wall_s"] / ref, 3) if ref else None
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
