"""Replays loretta's quarter-turn and scale search on a table of every hypothesis of LEVIR-GM pairs: which
hypothesis another search would keep, and what it would cost, without running it.

    .venv/bin/python bench/search_replay.py --data DIR [--split val] [--table FILE] [--capture-px 16]

For each pair the table holds what any search could look at, each with the milliseconds it took here: the
backbone passes (the reference, the orientation guess's batch, the sensed image at every quarter turn of the first
search scale), every mutual rate the search ranks turns by (the guess's, the steered ones of the first scale, the
real ones of the second scale, and, for comparison, the real ones of the first scale, which the search never pays
for), and all eight localizations (two search scales × four turns) with their confidence and their affine's
median error against the truth (a 32-px grid of matchable pixels, as ``bench/turn_stop.py``). The table is
written to ``--table`` (default: ``search-table-SPLIT.json`` in ``--data``) and read back on the next run;
a pair already in it is not computed again.

A search is a :class:`Policy`; its replay runs the shipped search's steps (the guess, then per scale the turns
ranked by a rate, a first new turn and, while the best confidence is below ``MORE_BELOW``, more; a hypothesis at
``SETTLE_CONFIDENCE`` settles the turn, one at ``SEARCH_STOP_CONFIDENCE`` stops the search) and adds up the
milliseconds of what it ran. ``default`` must reproduce the model's own search, pair by pair (kept turn, scale and
localization count; ``replay_mismatches`` counts the pairs where it does not). Per policy: the pairs whose kept
hypothesis changes, those of them that the default kept within ``--capture-px`` of the truth and the policy does
not (``lost``) and the reverse (``gained``), and the mean and median cost of the search per pair. For the default,
``cost_by_localizations``: the median cost of the pairs that ran 1, 2, … localizations.

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

RANKINGS = ("steered", "half", "steered+half", "full")  # what ranks the first scale's turns (see Policy)


@dataclasses.dataclass(frozen=True)
class Policy:
    """A search over the table's two scales. ``levels``: the order the scales run in after the guess (0: the
    first search scale, 1: the second); ``turns``: new ranked turns per scale (by scale index); ``rank``: what
    ranks the first scale's turns: ``steered`` (the shipped search: descriptors steered from the guess turn's),
    ``half`` (the second scale's real rates), ``steered+half`` (their sum), ``full`` (the first scale's real
    rates: a backbone pass for every turn, paid for); ``give_up``: the search stops before the first scale's
    ranked turns (the costly ones: a backbone pass each) while its best confidence is below this (0: never)."""

    levels: tuple = (0, 1)
    turns: tuple = (2, 2)
    rank: str = "steered"
    give_up: float = 0.0


POLICIES = {
    "default": Policy(),
    "second_scale_first": Policy(levels=(1, 0)),
    "one_turn_steered": Policy(turns=(1, 2)),
    "one_turn_steered+half": Policy(turns=(1, 2), rank="steered+half"),
    "one_turn_full_rates": Policy(turns=(1, 2), rank="full"),
    **{f"give_up_{v}": Policy(levels=(1, 0), give_up=v) for v in (0.04, 0.05, 0.06, 0.08)},
}


def timed(fn):
    """(fn(), milliseconds it took)."""
    t = time.perf_counter()
    out = fn()
    return out, 1000 * (time.perf_counter() - t)


def table_row(al, pair, capture_px: float) -> dict:
    """Every hypothesis, rate and backbone pass of one pair, with their milliseconds (see the module docstring)."""
    import numpy as np
    import torch

    from geoloc.aligners.loretta import _to_tensor
    from geoloc.models.loretta import model as loretta_model
    from geoloc.models.loretta.quarter_turns import confidence, turn_affine, turn_image

    model, size = al.model, al.config.input_size
    scales = model.config.search_scales
    if len(scales) != 2 or scales[0] * loretta_model.GUESS_FACTOR != scales[1]:
        raise SystemExit(f"the replay needs two search scales, the second the guess's: got {scales}")
    rate = loretta_model.mutual_rate
    q, r = _to_tensor(pair.ref, size), _to_tensor(pair.sen, size)
    with torch.inference_mode():
        turns = al.config.search_turns
        out, search_ms = timed(lambda: model.predict(q, r, True, search_turns=turns, steerer=al.steerer))
        f_r, ref_ms = timed(lambda: model._features(q))
        side, side_ms = timed(lambda: model._reference_side(f_r))
        unit_r = loretta_model.unit_descriptors(f_r)
        small_ref = model._backbone_input(loretta_model._rescale(q, loretta_model.GUESS_FACTOR))
        small = model._backbone_input(loretta_model._rescale(r, scales[1]))
        (g_r, *half), guess_ms = timed(
            lambda: model._features_batched([small_ref] + [turn_image(small, k) for k in range(4)])
        )
        full_in = model._backbone_input(r)
        full, pass_ms = zip(*(timed(lambda k=k: model._features(turn_image(full_in, k))) for k in range(4)))
        guess_rates = [timed(lambda g=g: float(rate(g_r, g))) for g in half]
        guess = int(np.argmax([v for v, _ in guess_rates]))
        steered = [timed(lambda k=k: float(rate(f_r, al.steerer(full[guess], k - guess), unit_r))) for k in range(4)]
        rates_half = [timed(lambda g=g: float(rate(f_r, g, unit_r))) for g in half]
        rates_full = [timed(lambda f=f: float(rate(f_r, f, unit_r))) for f in full]
        hyps = [
            timed(lambda f=f: model._localize(f_r, f, keep_logits=False, reference=side))
            for f in (*full, *half)  # hypothesis 4·level + turn, as the model's turn_confidence
        ]
    h, w = pair.ref.shape[:2]
    hs, ws = pair.sen.shape[:2]
    ys, xs = np.mgrid[16:h:32, 16:w:32]
    ok = pair.matchability[ys, xs] > 0
    pts = np.stack([(2 * xs[ok] + 1) / w - 1, (2 * ys[ok] + 1) / h - 1], -1)
    truth = pair.warp[ys[ok], xs[ok]]
    errors = []
    for i, (o, _) in enumerate(hyps):
        A = turn_affine(o["affine"][0].double(), -(i % 4)).numpy()  # in the unturned sensed frame
        err = np.linalg.norm((pts @ A[:, :2].T + A[:, 2] - truth) * [ws / 2, hs / 2], axis=1)
        errors.append(float(np.median(err)) if ok.any() else float("inf"))
    return {
        "pair": pair.id,
        "source": pair.meta.get("source"),
        "searched": {
            "turn": int(out["quarter_turns"][0]),
            "level": scales.index(float(out["search_scale"][0])),
            "localizations": int(out["localizations"]),
            "ms": round(search_ms, 2),
        },
        "guess": guess,
        "confidence": [float(confidence(o)[0]) for o, _ in hyps],
        "right": [e <= capture_px for e in errors],
        "rates": {
            "guess": [v for v, _ in guess_rates],
            "steered": [v for v, _ in steered],
            "half": [v for v, _ in rates_half],
            "full": [v for v, _ in rates_full],
        },
        "ms": {
            "fixed": ref_ms + side_ms + guess_ms + sum(t for _, t in guess_rates),
            "pass": list(pass_ms),
            "localize": [t for _, t in hyps],
            "rate_steered": [t for _, t in steered],
            "rate_half": [t for _, t in rates_half],
            "rate_full": [t for _, t in rates_full],
        },
    }


def replay(row: dict, policy: Policy, stop: float, settle: float, more_below: float) -> tuple[set, float]:
    """The hypotheses ``policy`` runs on a table row and the milliseconds they and their rankings took."""
    conf, ms = row["confidence"], row["ms"]
    ran, passes, cost, settled = set(), set(), ms["fixed"], None

    def run(h: int) -> None:
        nonlocal cost, settled
        if h in ran:
            return
        ran.add(h)
        cost += ms["localize"][h]
        if h < 4 and h not in passes:  # the first scale needs its own backbone pass of the turn
            passes.add(h)
            cost += ms["pass"][h]
        if settled is None and conf[h] >= settle:
            settled = h % 4

    def best() -> float:
        return max(conf[h] for h in ran)

    run(row["guess"])
    if best() >= stop:
        return ran, cost
    for level in policy.levels:
        if settled is not None:
            run(4 * level + settled)
            if best() >= stop:
                return ran, cost
            continue
        if level == 0 and best() < policy.give_up:
            return ran, cost
        done = [k for k in range(4) if 4 * level + k in ran]
        rates = _ranking(row, level, policy.rank)
        for k in range(4):
            if k not in done:
                cost += _rate_ms(row, level, policy.rank, k)
                if level == 0 and policy.rank == "full" and k not in passes:  # its rate needs the turn's own pass
                    passes.add(k)
                    cost += ms["pass"][k]
        order = done + sorted((k for k in range(4) if k not in done), key=lambda k: -rates[k])
        fresh = False
        for k in order[: min(policy.turns[level] + len(done), 4)]:
            if settled is not None:
                break
            if fresh and best() >= more_below:
                continue
            fresh = fresh or 4 * level + k not in ran
            run(4 * level + k)
            if best() >= stop:
                return ran, cost
    return ran, cost


def _ranking(row: dict, level: int, rank: str) -> list[float]:
    rates = row["rates"]
    if level == 1:
        return rates["half"]
    if rank == "steered+half":
        return [a + b for a, b in zip(rates["steered"], rates["half"])]
    return rates[rank]


def _rate_ms(row: dict, level: int, rank: str, k: int) -> float:
    """What rating turn k at ``level`` costs (a ``full`` rate's backbone pass aside: :func:`replay` adds it)."""
    ms = row["ms"]
    if level == 1:
        return ms["rate_half"][k]
    parts = {
        "steered": ("rate_steered",),
        "half": ("rate_half",),
        "steered+half": ("rate_steered", "rate_half"),
        "full": ("rate_full",),
    }
    return sum(ms[p][k] for p in parts[rank])


def kept(row: dict, ran: set) -> int:
    """The hypothesis a search that ran ``ran`` keeps: the most confident, the first of ties."""
    return max(sorted(ran), key=lambda h: row["confidence"][h])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a LEVIR-GM folder")
    ap.add_argument("--split", default="val")
    ap.add_argument("--table", type=Path, default=None, help="the hypothesis table (default: in --data)")
    ap.add_argument("--capture-px", type=float, default=16.0, help="a hypothesis this close to the truth is right")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = ap.parse_args(argv)

    import torch

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.models.loretta import model as loretta_model

    torch.set_num_threads(args.threads)
    ds = LevirGMDataset(args.data, args.split)
    path = args.table or args.data / f"search-table-{args.split}.json"
    rows = json.loads(path.read_text()) if path.is_file() else []
    done = {row["pair"] for row in rows}
    al = LorettaAligner()
    for i in range(len(ds)):
        pair = ds[i]
        if pair.id in done:
            continue
        if not rows:  # a warm-up, so that the first pair's times are not the runtime's first calls
            table_row(al, pair, args.capture_px)
        rows.append(table_row(al, pair, args.capture_px))
        path.write_text(json.dumps(rows))
        print(f"pair {i + 1}/{len(ds)}", file=sys.stderr)

    limits = (loretta_model.SEARCH_STOP_CONFIDENCE, loretta_model.SETTLE_CONFIDENCE, loretta_model.MORE_BELOW)
    base = [replay(row, POLICIES["default"], *limits) for row in rows]
    mismatches = sum(
        (kept(row, ran) % 4, kept(row, ran) // 4, len(ran))
        != tuple(row["searched"][k] for k in ("turn", "level", "localizations"))
        for row, (ran, _) in zip(rows, base)
    )
    report = {"benchmark": "search_replay", "data": str(args.data), "split": args.split, "pairs": len(rows)}
    report["replay_mismatches"] = mismatches
    report["search_ms_median"] = round(statistics.median(row["searched"]["ms"] for row in rows), 1)
    by_count = {}
    for ran, cost in base:
        by_count.setdefault(len(ran), []).append(cost)
    report["cost_by_localizations"] = {
        str(n): {"pairs": len(c), "median_ms": round(statistics.median(c), 1)} for n, c in sorted(by_count.items())
    }
    report["policies"] = {}
    for name, policy in POLICIES.items():
        entry = {"changed": 0, "lost": [], "gained": []}
        costs = []
        for row, (ran0, _) in zip(rows, base):
            ran, cost = replay(row, policy, *limits)
            costs.append(cost)
            h0, h = kept(row, ran0), kept(row, ran)
            if h != h0:
                entry["changed"] += 1
                if row["right"][h0] and not row["right"][h]:
                    entry["lost"].append(row["pair"])
                if row["right"][h] and not row["right"][h0]:
                    entry["gained"].append(row["pair"])
        entry["cost_ms_mean"] = round(statistics.mean(costs), 1)
        entry["cost_ms_median"] = round(statistics.median(costs), 1)
        report["policies"][name] = entry
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
