"""Two-stage LoRetta training on LEVIR-GM pairs.

Stage 1 (``localization``) trains the backbone (loretta-s), transformer, correlation and coarse heads with the
coarse, classification and affine losses; stage 2 (``registration``) freezes that branch and trains VGG19 +
refiners with the multi-scale regression/matchability losses (weights: ``geoloc.models.loretta.losses``).
AdamW (weight decay 0.1), linear warm-up + cosine LR, gradient clipping. Every ``checkpoint_every`` steps the
full training state (model without a pretrained backbone, optimizer, stage, step, RNG states, best score) goes
to ``<out>/last.pt``; resuming from it, or from a state file the user gives (training then goes on in another
output folder), continues bit for bit. Validation scores the model's own dense warp (EPE → PCK/AUC with
``geoloc.evaluation.metrics``) on whole val pairs; the best by val AUC is kept as a LoRetta checkpoint
(``best_stage1.pt``, ``best.pt``). Stage 2 starts from the best stage-1 weights.

Samples are dicts as produced by ``geoloc.levirgm.dataset.torch_dataset``: ``ref``/``sensed`` (3, H, W) float in
[0, 1], ``warp`` (H, W, 2) normalized reference → sensed, ``matchability`` (H, W), ``affine`` (2, 3).
"""

from __future__ import annotations

import json
import math
import random
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from geoloc.errors import InputError
from geoloc.evaluation.metrics import AUC_THRESHOLDS, PCK_THRESHOLDS, endpoint_errors, normalized_to_pixels, pck
from geoloc.evaluation.metrics import auc as auc_of
from geoloc.models.loretta import LorettaModel, preset
from geoloc.models.loretta.checkpoint import atomic_torch_save, load_checkpoint, save_checkpoint, trained_state
from geoloc.models.loretta.quarter_turns import cancel_turns
from geoloc.models.loretta.warp import apply_affine, pixel_centers
from geoloc.run.atomicio import atomic_write_bytes
from geoloc.training.config import STAGE_NAMES, TrainConfig
from geoloc.training.feature_cache import CachedFeatures

STATE_FORMAT = "geoloc.loretta.train-state"


# ---------------------------------------------------------------------------------------------- crops
def _norm_map(crop: int, full: int, origin: int) -> tuple[float, float]:
    """Crop-normalized → full-normalized coordinate along one axis: u = a·u' + b (align_corners=False)."""
    return crop / full, crop / full - 1 + 2 * origin / full


def random_crop(
    sample: dict, size: int, rng: np.random.Generator, min_matchable: float = 0.05, tries: int = 10
) -> dict:
    """Cut corresponding ``size``² crops from the reference and the sensed image at full resolution.

    A matchable reference pixel p is drawn, the reference crop is placed around p and the sensed crop around W̄(p)
    (each with a random offset of up to size/4), then warp, matchability (0 where W̄ leaves the sensed crop) and
    affine are re-expressed in the crops' normalized frames. Images smaller than ``size`` are returned as is.
    """
    ref, sen = sample["ref"], sample["sensed"]
    H, W = ref.shape[-2:]
    Hs, Ws = sen.shape[-2:]
    if size >= min(H, W, Hs, Ws):
        return sample
    warp = torch.nan_to_num(sample["warp"].double())
    match = sample["matchability"].double() * torch.isfinite(sample["warp"]).all(-1)
    wpx = torch.stack([Ws / 2 * (warp[..., 0] + 1) - 0.5, Hs / 2 * (warp[..., 1] + 1) - 0.5], -1)
    ys, xs = torch.nonzero(match > 0.5, as_tuple=True)
    best = None
    for _ in range(tries):
        if len(ys):
            k = int(rng.integers(len(ys)))
            p = (float(xs[k]), float(ys[k]))
            q = tuple(float(v) for v in wpx[ys[k], xs[k]])
        else:
            p = (float(rng.uniform(0, W)), float(rng.uniform(0, H)))
            q = (float(rng.uniform(0, Ws)), float(rng.uniform(0, Hs)))
        j = rng.integers(-(size // 4), size // 4 + 1, size=4)
        orx = int(np.clip(round(p[0] - size / 2 + j[0]), 0, W - size))
        ory = int(np.clip(round(p[1] - size / 2 + j[1]), 0, H - size))
        osx = int(np.clip(round(q[0] - size / 2 + j[2]), 0, Ws - size))
        osy = int(np.clip(round(q[1] - size / 2 + j[3]), 0, Hs - size))
        w = wpx[ory : ory + size, orx : orx + size] - wpx.new_tensor([osx, osy])
        wn = (w + 0.5) * (2 / size) - 1
        m = match[ory : ory + size, orx : orx + size] * ((wn.abs() <= 1).all(-1))
        score = float(m.mean())
        if best is None or score > best[0]:
            best = (score, orx, ory, osx, osy, wn, m)
        if score >= min_matchable:
            break
    _, orx, ory, osx, osy, wn, m = best
    ax, bx = _norm_map(size, W, orx)
    ay, by = _norm_map(size, H, ory)
    R = torch.tensor([[ax, 0, bx], [0, ay, by], [0, 0, 1]], dtype=torch.float64)
    sx, tx = _norm_map(size, Ws, osx)
    sy, ty = _norm_map(size, Hs, osy)
    S_inv = torch.tensor([[1 / sx, 0, -tx / sx], [0, 1 / sy, -ty / sy], [0, 0, 1]], dtype=torch.float64)
    A = torch.cat([sample["affine"].double(), torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)])
    out = dict(sample)
    out.update(
        ref=ref[:, ory : ory + size, orx : orx + size].contiguous(),
        sensed=sen[:, osy : osy + size, osx : osx + size].contiguous(),
        warp=wn.float().contiguous(),
        matchability=m.float().contiguous(),
        affine=(S_inv @ A @ R)[:2].float(),
    )
    return out


@torch.no_grad()
def within_capture(A: torch.Tensor, batch: dict, capture_px: float) -> torch.Tensor:
    """(B, H, W) float: 1 where the affine A (B, 2, 3) puts the reference pixel within ``capture_px`` sensed
    pixels of its true position W̄ (the residual a refiner can still undo), else 0."""
    b, H, W, _ = batch["warp"].shape
    Hs, Ws = batch["sensed"].shape[-2:]
    pA = apply_affine(A.to(batch["warp"].dtype), pixel_centers(H, W, A.device, batch["warp"].dtype).expand(b, H, W, 2))
    err = ((pA - torch.nan_to_num(batch["warp"], nan=1e6)) * pA.new_tensor([Ws / 2, Hs / 2])).norm(dim=-1)
    return (err <= capture_px).to(batch["matchability"].dtype)


def collate(samples: Sequence[dict]) -> dict:
    """Stack the tensor fields of a list of samples into a batch (with the cached ``f_ref``/``f_sen`` when the
    samples carry them)."""
    keys = ("ref", "sensed", "warp", "matchability", "affine")
    if all("f_ref" in s for s in samples):
        keys += ("f_ref", "f_sen")
    return {k: torch.stack([s[k] for s in samples]) for k in keys}


# ---------------------------------------------------------------------------------------------- validation
@torch.no_grad()
def evaluate_dense(model: LorettaModel, samples: Sequence[dict], device: str = "cpu") -> dict:
    """Score the model's dense warp W_f (:meth:`LorettaModel.predict`, so with the quarter-turn search where the
    model has one) on whole pairs: mean over pairs of AUC and PCK@1/2/3/5/10 (fractions), EPE on M̄ = 1 in sensed
    pixels (as the benchmark's metrics, but without the RANSAC → TPS back-end)."""
    was_training = model.training
    model.eval()
    aucs, pcks = [], []
    try:
        for s in samples:
            out = model.predict(s["ref"][None].to(device), s["sensed"][None].to(device))
            hs, ws = s["sensed"].shape[-2:]
            pred = normalized_to_pixels(out["warp"][0].double().cpu().numpy(), ws, hs)
            gt = normalized_to_pixels(s["warp"].double().numpy(), ws, hs)
            e = endpoint_errors(pred, gt, s["matchability"].numpy() > 0.5)
            if e.size == 0:
                continue
            aucs.append(auc_of(e, AUC_THRESHOLDS))
            pcks.append(pck(e, PCK_THRESHOLDS))
    finally:
        model.train(was_training)
    if not aucs:
        raise InputError("no validation pair has a matchable pixel")
    p = np.mean(pcks, axis=0)
    return {
        "auc": float(np.mean(aucs)),
        **{f"pck@{t:g}": float(v) for t, v in zip(PCK_THRESHOLDS, p)},
        "n_pairs": len(aucs),
    }


# ---------------------------------------------------------------------------------------------- trainer
def lr_factor(step: int, total: int, warmup: int, min_ratio: float) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine from 1 to ``min_ratio`` at ``total``."""
    if warmup and step < warmup:
        return (step + 1) / warmup
    span = max(total - warmup, 1)
    t = min(max(step - warmup, 0) / span, 1.0)
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * t))


def _ignore(*_) -> None:
    pass


@dataclass(frozen=True)
class TrainProgress:
    """What a :class:`Trainer` reports as it runs: ``on_step(stage, step, total, parts)`` after every optimizer
    step (the CLI's progress bar), ``on_event(record)`` with each validation record, ``on_cache(done, total)``
    while the feature cache is built."""

    on_step: Callable[[int, int, int, dict], None] = _ignore
    on_event: Callable[[dict], None] = _ignore
    on_cache: Callable[[int, int], None] | None = None


class Trainer:
    """``Trainer(cfg, train_set, val_set, out_dir).run(stages=(1, 2), resume=False)``.

    ``train_set``/``val_set``: indexable sequences of sample dicts (``torch_dataset``); ``init``: a LoRetta
    checkpoint to start from (e.g. a stage-1 result for ``stages=(2,)``); ``progress``: the callbacks it reports
    to. ``feature_cache``: a folder for the frozen backbone's features of the training pairs
    (:mod:`geoloc.training.feature_cache`; built on first use), which every step then reads instead of running
    the backbone. Files in ``out_dir``: ``last.pt`` (training state),
    ``best_stage1.pt``/``best.pt`` (LoRetta checkpoints, best val AUC), ``log.jsonl`` (loss parts every
    ``log_every`` steps, validations).
    """

    def __init__(
        self,
        cfg: TrainConfig,
        train_set,
        val_set,
        out_dir,
        device: str = "cpu",
        init: str | None = None,
        progress: TrainProgress = TrainProgress(),
        feature_cache: str | Path | None = None,
    ):
        if len(train_set) == 0:
            raise InputError("the training set is empty")
        self.cfg = cfg
        self.train_set, self.val_set = train_set, val_set
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.device = device
        self.progress = progress
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        random.seed(cfg.seed)
        if init is not None:
            self.model = load_checkpoint(init, device, cfg.backbone_weights)
        else:
            overrides = {"backbone_weights": cfg.backbone_weights} if cfg.backbone_weights else {}
            self.model = LorettaModel(preset(cfg.model_preset, **overrides)).to(device)
        self.stage, self.step, self.best_auc = 1, 0, -1.0
        self.optimizer = None
        self._val_samples = None
        if feature_cache is not None:  # the frozen backbone runs once per training pair, not once per step
            if cfg.crop:
                raise InputError("the feature cache holds whole pairs: train with crop=None (--set crop=null)")
            self.train_set = CachedFeatures(self.model, train_set, feature_cache, progress.on_cache)

    # -- pieces
    @property
    def stage_name(self) -> str:
        return STAGE_NAMES[self.stage]

    def _make_optimizer(self):
        self.model.set_stage(self.stage_name)
        self.model.train()
        return torch.optim.AdamW(
            self.model.trainable_parameters(),
            lr=self.cfg.lr(self.stage),
            weight_decay=self.cfg.weight_decay,
            betas=tuple(self.cfg.betas),
        )

    def batch_for(self, stage: int, step: int) -> dict:
        """The training batch of ``step`` in ``stage``: random pairs and random corresponding crops drawn from an
        RNG seeded by (seed, stage, step), so a batch depends on nothing else (resume and prefetch are exact)."""
        rng = np.random.default_rng([self.cfg.seed, stage, step])
        idx = rng.integers(len(self.train_set), size=self.cfg.batch(stage))
        samples = [self.train_set[int(i)] for i in idx]
        if self.model.config.quarter_turns:  # the model learns the residual rotation; inference searches the turns
            samples = [cancel_turns(s) for s in samples]
        if self.cfg.crop:
            samples = [random_crop(s, self.cfg.crop, rng, self.cfg.min_crop_matchable) for s in samples]
        return collate(samples)

    def batch_loss(self, batch: dict):
        desc = (batch["f_ref"], batch["f_sen"]) if "f_ref" in batch else None
        out = self.model(batch["ref"], batch["sensed"], localization_only=self.stage == 1, descriptors=desc)
        if self.stage == 2 and self.cfg.capture_px:
            batch = dict(
                batch, matchability=batch["matchability"] * within_capture(out["affine"], batch, self.cfg.capture_px)
            )
        return self.model.loss(out, batch, self.stage_name, self.cfg.lambda_cls)

    def train_step(self, batch: dict) -> dict:
        """One optimizer step on ``batch``; returns the loss parts (before the step) and the learning rate."""
        if self.optimizer is None:
            self.optimizer = self._make_optimizer()
        lr = self.cfg.lr(self.stage) * lr_factor(
            self.step, self.cfg.steps(self.stage), self.cfg.warmup_steps, self.cfg.min_lr_ratio
        )
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        total, parts = self.batch_loss(batch)
        if not torch.isfinite(total):
            raise InputError(f"non-finite training loss at stage {self.stage} step {self.step}: {parts}")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.cfg.grad_clip:
            parts["grad_norm"] = float(
                torch.nn.utils.clip_grad_norm_(self.model.trainable_parameters(), self.cfg.grad_clip)
            )
        self.optimizer.step()
        self.step += 1
        return parts | {"lr": lr}

    def validation_samples(self) -> list:
        if self._val_samples is None:
            n = min(self.cfg.val_pairs, len(self.val_set))
            self._val_samples = [self.val_set[i] for i in range(n)]
        return self._val_samples

    def validate(self) -> dict:
        return evaluate_dense(self.model, self.validation_samples(), self.device)

    # -- persistence
    def _log(self, record: dict) -> None:
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()

    def save_state(self) -> None:
        state = {
            "format": STATE_FORMAT,
            "train_config": self.cfg.to_dict(),
            "stage": self.stage,
            "step": self.step,
            "best_auc": self.best_auc,
            "model": trained_state(self.model),
            "model_config": self.model.config.to_dict(),
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "python": random.getstate()},
        }
        atomic_torch_save(state, self.out / "last.pt")

    def load_state(self, path: str | Path | None = None) -> None:
        """Continue from the training state ``path`` (default ``<out>/last.pt``). A state from another folder
        brings that folder's best models along (when this one has none), so selection and stage 2 go on from them."""
        if path is None:
            path = self.out / "last.pt"
            if not path.is_file():
                raise InputError(
                    "nothing to resume: no last.pt in the output folder",
                    path=self.out,
                    hint="start without --resume, or give a state with --resume-from",
                )
        path = Path(path)
        if not path.is_file():
            raise InputError(
                "nothing to resume: no such training state",
                path=path,
                hint="give the last.pt of an earlier run's output folder",
            )
        state = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise InputError("not a geoloc training state", path=path)
        # a state saved before a config field existed holds that field's default
        if type(self.model.config).from_dict(state["model_config"]) != self.model.config:
            raise InputError("the saved training state holds another model configuration", path=path)
        wanted = trained_state(self.model)
        if set(state["model"]) != set(wanted):
            raise InputError("the saved training state does not match the model's parameters", path=path)
        self.model.load_state_dict(state["model"], strict=False)  # a pretrained backbone loads its own weights
        self.stage, self.step, self.best_auc = state["stage"], state["step"], state["best_auc"]
        self.optimizer = self._make_optimizer()
        if state["optimizer"] is not None:
            self.optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng"]["torch"])
        random.setstate(state["rng"]["python"])
        if path.resolve().parent != self.out.resolve():
            for name in ("best_stage1.pt", "best.pt"):
                if (path.parent / name).is_file() and not (self.out / name).exists():
                    atomic_write_bytes(self.out / name, (path.parent / name).read_bytes())

    def _save_best(self, name: str, metrics: dict) -> None:
        meta = {"stage": self.stage, "step": self.step, "val": metrics, "train_config": self.cfg.to_dict()}
        save_checkpoint(self.model, self.out / name, meta=meta)

    def _validate_and_select(self, best_name: str) -> dict:
        t0 = time.perf_counter()
        metrics = self.validate()
        improved = metrics["auc"] > self.best_auc
        if improved:
            self.best_auc = metrics["auc"]
            self._save_best(best_name, metrics)
        rec = {
            "event": "val",
            "stage": self.stage,
            "step": self.step,
            **metrics,
            "best": improved,
            "seconds": round(time.perf_counter() - t0, 2),
        }
        self._log(rec)
        self.progress.on_event(rec)
        return metrics

    # -- main loop
    def run(self, stages: Sequence[int] = (1, 2), resume: bool | str | Path = False) -> dict:
        """Train the given stages in order; with ``resume`` continue from ``<out>/last.pt`` (``True``) or from the
        training state at that path. Returns a summary."""
        stages = tuple(sorted(set(stages)))
        if not stages or any(s not in STAGE_NAMES for s in stages):
            raise InputError(f"stages must be 1 and/or 2, got {stages}")
        if resume is not False:
            self.load_state(None if resume is True else resume)
            if self.stage not in stages:
                raise InputError(f"the saved state is in stage {self.stage}, not in the requested stages {stages}")
        else:
            self.stage, self.step = stages[0], 0
        t_start = time.perf_counter()
        summary = {"stages": {}}
        for stage in stages:
            if stage < self.stage:
                continue
            if stage != self.stage:
                self._begin_stage(stage)
            best_name = "best_stage1.pt" if stage == 1 else "best.pt"
            total = self.cfg.steps(stage)
            if self.optimizer is None:
                self.optimizer = self._make_optimizer()
            if self.step == 0:
                self._validate_and_select(best_name)  # the starting point competes too
            t0 = time.perf_counter()
            with ThreadPoolExecutor(1) as pool:  # the next batch loads while this step computes
                pending = pool.submit(self.batch_for, stage, self.step)
                while self.step < total:
                    batch = pending.result()
                    if self.step + 1 < total:
                        pending = pool.submit(self.batch_for, stage, self.step + 1)
                    parts = self.train_step({k: v.to(self.device) for k, v in batch.items()})
                    if self.step % self.cfg.log_every == 0 or self.step == total:
                        self._log({"event": "train", "stage": stage, "step": self.step, **parts})
                    if self.step % self.cfg.val_every == 0 or self.step == total:
                        self._validate_and_select(best_name)
                    if self.step % self.cfg.checkpoint_every == 0 or self.step == total:
                        self.save_state()
                    self.progress.on_step(stage, self.step, total, parts)
            summary["stages"][stage] = {
                "steps": total,
                "best_val_auc": self.best_auc,
                "seconds_this_run": round(time.perf_counter() - t0, 1),
            }
            if stage == 1 and 2 in stages:
                self._begin_stage(2)
        if stages[-1] == 1 and (self.out / "best_stage1.pt").is_file():
            # stage 1 alone: its best model is also the overall result
            best = load_checkpoint(self.out / "best_stage1.pt", "cpu", self.cfg.backbone_weights)
            save_checkpoint(
                best, self.out / "best.pt", meta=torch.load(self.out / "best_stage1.pt", weights_only=True)["meta"]
            )
        summary.update(
            best=str(self.out / "best.pt"), best_val_auc=self.best_auc, seconds=round(time.perf_counter() - t_start, 1)
        )
        return summary

    def _begin_stage(self, stage: int) -> None:
        """Move to ``stage``: stage 2 starts from the best stage-1 weights (when this run produced them)."""
        best1 = self.out / "best_stage1.pt"
        if stage == 2 and self.stage == 1 and best1.is_file():
            best = load_checkpoint(best1, self.device, self.cfg.backbone_weights)
            self.model.load_state_dict(best.state_dict())
        self.stage, self.step, self.best_auc = stage, 0, -1.0
        self.optimizer = self._make_optimizer()
        self.save_state()
