"""``geoloc train``: two-stage LoRetta training on a LEVIR-GM dataset (checkpoints, resume, val-AUC selection)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from geoloc.aligners.registry import resolve_device
from geoloc.cli.common import (
    DeviceOpt,
    LevirGMDataOpt,
    OutOpt,
    QuietOpt,
    ResumeOpt,
    check_device,
    err_console,
    handle_errors,
    print_json,
    progress_bar,
)
from geoloc.errors import InputError
from geoloc.levirgm.dataset import torch_dataset
from geoloc.run.atomicio import atomic_write_text
from geoloc.training.config import train_preset


def _parse_sets(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


@handle_errors
def train_command(
    data: LevirGMDataOpt = ...,
    out: OutOpt = ...,
    preset_name: str = typer.Option(
        "loretta-s-cpu", "--preset", help="Training preset: loretta-s-cpu | loretta-l-gpu."
    ),
    stage: str = typer.Option("both", "--stage", help="1 (localization), 2 (registration) or both."),
    resume: ResumeOpt = False,
    resume_from: Optional[Path] = typer.Option(
        None,
        "--resume-from",
        help="Continue from this training state "
        "(an earlier run's last.pt; its best models come along), "
        "writing into --out.",
    ),
    steps: Optional[int] = typer.Option(None, "--steps", min=0, help="Override the steps of each selected stage."),
    init: Optional[Path] = typer.Option(
        None, "--init", help="Start from this LoRetta checkpoint (default for --stage 2: <out>/best_stage1.pt)."
    ),
    backbone_weights: Optional[Path] = typer.Option(
        None, "--backbone-weights", help="DINOv3 ViT-L/16 weights (loretta-l)."
    ),
    sets: Optional[List[str]] = typer.Option(
        None, "--set", help="Override a TrainConfig field, KEY=VALUE (repeatable), e.g. --set lr_1=5e-4."
    ),
    device: DeviceOpt = "auto",
    feature_cache: bool = typer.Option(
        True,
        "--feature-cache/--no-feature-cache",
        help="Compute a frozen "
        "backbone's features of the training pairs once (<data>/train/features) "
        "instead of at every step (whole-pair presets only).",
    ),
    quiet: QuietOpt = False,
):
    """Train LoRetta on the --data folder's train/ and val/ splits: stage 1 localization, stage 2 registration
    (localization frozen); best model by val AUC. OUT holds last.pt (the training state), best.pt and log.jsonl."""
    check_device(device)
    from geoloc.models.loretta import preset
    from geoloc.training.trainer import Trainer, TrainProgress

    stages = {"1": (1,), "2": (2,), "both": (1, 2)}.get(stage)
    if stages is None:
        raise InputError(f"--stage must be 1, 2 or both, got {stage!r}")
    overrides = _parse_sets(sets or [])
    if backbone_weights is not None:
        overrides["backbone_weights"] = str(backbone_weights)
    if steps is not None:
        overrides.update({f"steps_{s}": steps for s in stages})
    cfg = train_preset(preset_name, **overrides)
    if init is None and stages == (2,) and not resume and resume_from is None:
        init = out / "best_stage1.pt"
        if not init.is_file():
            raise InputError(
                "--stage 2 needs a trained localization branch",
                path=init,
                hint="run --stage 1 first or pass --init CHECKPOINT",
            )
    train_set, val_set = torch_dataset(data, "train"), torch_dataset(data, "val")
    dev = resolve_device(device)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "train_config.json", json.dumps(cfg.to_dict(), indent=2))
    n_val = min(cfg.val_pairs, len(val_set))
    err_console.print(
        f"train: {len(train_set)} pairs, val: {len(val_set)} pairs (scoring {n_val}), device {dev}, "
        f"preset {preset_name}",
        highlight=False,
    )
    total = sum(cfg.steps(s) for s in stages)
    offset = {1: 0, 2: cfg.steps(1) if 1 in stages else 0}
    seen = [0]
    with progress_bar("train", total, enabled=not quiet) as advance:

        def on_step(st, step, n, parts):
            keys = ("total", "reg_c", "cls", "aff") if st == 1 else ("total", "reg_16", "reg_4", "reg_1", "mat_1")
            done = offset[st] + step  # a resumed run jumps to its saved position
            advance(done - seen[0], f"stage {st} {step}/{n} " + " ".join(f"{k} {parts[k]:.3g}" for k in keys))
            seen[0] = done

        def on_event(rec):
            err_console.print(
                f"val stage {rec['stage']} step {rec['step']}: AUC {100 * rec['auc']:.2f} "
                f"PCK@1 {100 * rec['pck@1']:.2f} PCK@5 {100 * rec['pck@5']:.2f}" + (" (best)" if rec["best"] else ""),
                highlight=False,
            )

        def on_cache(done, n):
            if done == 1 or done % 500 == 0 or done == n:
                err_console.print(f"feature cache: {done}/{n} pairs", highlight=False)

        use_cache = feature_cache and cfg.crop is None and preset(cfg.model_preset).backbone_frozen
        trainer = Trainer(
            cfg,
            train_set,
            val_set,
            out,
            device=dev,
            init=str(init) if init else None,
            progress=TrainProgress(on_step, on_event, on_cache),
            feature_cache=data / "train" / "features" if use_cache else None,
        )
        summary = trainer.run(stages, resume=resume_from if resume_from is not None else resume)
    print_json(summary)


def register(app: typer.Typer) -> None:
    app.command("train")(train_command)
