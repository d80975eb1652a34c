"""Training configurations (frozen) and the named presets.

- ``loretta-s-cpu``: the first CPU run (800 pairs, see MODEL_CARD.md);
- ``loretta-s-cpu-long``: the long, resumable CPU run on the feature cache (see MODEL_CARD.md);
- ``loretta-xs-cpu``: the run behind the shipped ``loretta-xs`` weights (see MODEL_CARD.md);
- ``loretta-l-gpu``: documented settings for the full model (DINOv3 ViT-L/16 backbone) on one GPU — not run here.
"""

from __future__ import annotations

import dataclasses

from geoloc.config.frozen import FrozenConfig
from geoloc.config.presets import named_preset
from geoloc.errors import ConfigError

STAGE_NAMES = {1: "localization", 2: "registration"}


@dataclasses.dataclass(frozen=True)
class TrainConfig(FrozenConfig):
    """Everything one training run needs besides the data and output folders.

    ``crop``: side (multiple of 16) of the random training crops cut from each pair at full resolution (pixel scale
    kept, so the model sees the same ground sampling as at 512² inference); None trains on whole pairs.
    Per stage (1 = localization, 2 = registration): steps, batch size, peak learning rate. The LR warms up linearly
    for ``warmup_steps`` and then follows a cosine down to ``min_lr_ratio`` × peak.
    ``val_every`` steps (and at each stage's end) the model's own dense warp is scored on ``val_pairs`` pairs of
    the val split (AUC, as in the benchmark metrics); the best one by val AUC is kept as ``best.pt``.
    ``lambda_cls``: weight of the coarse classification loss (the paper's 1e-4 by default). ``capture_px``
    (stage 2): supervise registration only where the frozen affine lands within this many sensed pixels of the
    truth (the refiners' capture range); elsewhere the matchability target is 0 (None: everywhere).
    """

    model_preset: str = "loretta-s"
    backbone_weights: str | None = None
    crop: int | None = 256
    min_crop_matchable: float = 0.05
    steps_1: int = 1000
    steps_2: int = 500
    batch_1: int = 4
    batch_2: int = 2
    lr_1: float = 1e-3
    lr_2: float = 1e-3
    weight_decay: float = 0.1
    lambda_cls: float = 1e-4
    capture_px: float | None = None
    betas: tuple = (0.9, 0.999)
    warmup_steps: int = 50
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    checkpoint_every: int = 50
    val_every: int = 200
    val_pairs: int = 20
    log_every: int = 10
    seed: int = 0
    threads: int | None = 2
    num_workers: int = 0

    def __post_init__(self):
        if self.crop is not None and (self.crop < 64 or self.crop % 16):
            raise ConfigError(f"crop must be a multiple of 16 and ≥ 64, got {self.crop}")
        for name in ("steps_1", "steps_2"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        for name in ("batch_1", "batch_2", "checkpoint_every", "val_every", "val_pairs", "log_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if self.capture_px is not None and self.capture_px <= 0:
            raise ConfigError(f"capture_px must be > 0, got {self.capture_px}")
        if self.lr_1 <= 0 or self.lr_2 <= 0 or self.weight_decay < 0 or self.lambda_cls < 0:
            raise ConfigError("learning rates must be > 0, weight_decay and lambda_cls ≥ 0")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ConfigError(f"min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")

    def steps(self, stage: int) -> int:
        return self.steps_1 if stage == 1 else self.steps_2

    def batch(self, stage: int) -> int:
        return self.batch_1 if stage == 1 else self.batch_2

    def lr(self, stage: int) -> float:
        return self.lr_1 if stage == 1 else self.lr_2


PRESETS: dict[str, dict] = {
    # 2 shared CPU cores, ~50 min for both stages (the run behind the shipped checkpoint; MODEL_CARD.md). Whole
    # 512² pairs: in crops cut around corresponding points the same-position shortcut of the positional encoding
    # pays, and P got worse on whole pairs. The classification weight is raised from the paper's 1e-4 (the
    # summed CE was ~5 % of the stage-1 loss and P did not move). Stage 2 learns only within the refiners'
    # capture range of the frozen affine (the 1/16 refiner sees ±5 tokens = ±80 px).
    "loretta-s-cpu": {
        "model_preset": "loretta-s",
        "crop": None,
        "steps_1": 1200,
        "steps_2": 800,
        "batch_1": 2,
        "batch_2": 2,
        "lr_1": 3e-4,
        "lr_2": 5e-4,
        "lambda_cls": 3e-3,
        "capture_px": 48.0,
        "warmup_steps": 50,
        "checkpoint_every": 100,
        "val_every": 300,
        "val_pairs": 24,
        "threads": 2,
    },
    # The long CPU run on the feature cache (geoloc train --feature-cache, the default): stage 1 only reads cached
    # XFeat features, so a step costs the transformer, correlation and heads. Checkpoints every ~3 minutes; a later
    # run continues it with --resume (same data, same schedule).
    "loretta-s-cpu-long": {
        "model_preset": "loretta-s",
        "crop": None,
        "steps_1": 20_000,
        "steps_2": 2000,
        "batch_1": 4,
        "batch_2": 2,
        "lr_1": 3e-4,
        "lr_2": 5e-4,
        "lambda_cls": 3e-3,
        "capture_px": 48.0,
        "warmup_steps": 100,
        "checkpoint_every": 200,
        "val_every": 500,
        "val_pairs": 24,
        "threads": 1,
    },
    # One 80 GB GPU, full 512² pairs, frozen DINOv3 ViT-L/16 (pass backbone_weights=PATH). Not run here.
    "loretta-l-gpu": {
        "model_preset": "loretta-l",
        "crop": None,
        "steps_1": 100_000,
        "steps_2": 100_000,
        "batch_1": 8,
        "batch_2": 8,
        "lr_1": 1e-4,
        "lr_2": 2e-4,
        "warmup_steps": 1000,
        "checkpoint_every": 1000,
        "val_every": 5000,
        "val_pairs": 200,
        "threads": None,
        "num_workers": 8,
    },
}

# loretta-xs (no attention layers) on the feature cache: the loretta-s-cpu schedule, stage 1 only (the fine stage
# registers), selected on 48 val pairs with the photo gap (the pairs it is trained on have it too)
PRESETS["loretta-xs-cpu"] = {
    **PRESETS["loretta-s-cpu"],
    "model_preset": "loretta-xs",
    "steps_2": 0,
    "val_every": 150,
    "val_pairs": 48,
    "threads": 1,
}


def train_preset(name: str, **overrides) -> TrainConfig:
    """The named training preset with optional field overrides."""
    return named_preset(TrainConfig, PRESETS, name, "training", **overrides)
