"""The LoRetta model: frozen/compact backbone → multi-view Transformer → global correlation with no-match →
match embedding → coarse warp/matchability → affine locator → affine warp → VGG19 pyramid + refiners."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.profiler import record_function

from geoloc.errors import InputError
from geoloc.models.loretta.affine import locate_affine, locate_affine_robust
from geoloc.models.loretta.backbones import build_backbone, channel_mean
from geoloc.models.loretta.config import LorettaConfig
from geoloc.models.loretta.correlation import GlobalCorrelation
from geoloc.models.loretta.heads import MatchabilityHead, MatchEmbedding, WarpHead, grid_max, local_softargmax
from geoloc.models.loretta.losses import LAMBDA_CLS, STAGES, loretta_loss
from geoloc.models.loretta.onednn import matmul_nt
from geoloc.models.loretta.quarter_turns import confidence, turn_affine, turn_image, turn_points
from geoloc.models.loretta.refiner import Refiner
from geoloc.models.loretta.steerer import QuarterTurnSteerer
from geoloc.models.loretta.transformer import MultiViewTransformer
from geoloc.models.loretta.vgg import VGG19Pyramid
from geoloc.models.loretta.warp import affine_backward_warp, apply_affine, inside, pixel_centers, resize, sample

# stage labels for torch.profiler (bench/speed.py sums them); free when no profiler runs
STAGE_BACKBONE, STAGE_TRANSFORMER, STAGE_HEADS, STAGE_AFFINE, STAGE_RATE = (
    "loretta.backbone",
    "loretta.transformer",
    "loretta.heads",
    "loretta.affine",
    "loretta.search.mutual_rate",
)
REFINE_SCALES = (16, 8, 4)
UPSAMPLED_SCALES = (2, 1)
NO_MATCH_LOGIT = -10.0  # matchability logit outside the sensed image
# the search stops once every pair has a hypothesis this confident: on the 48 LEVIR-GM val pairs the exhaustive
# search's winner was the first hypothesis to reach it in each of the 4 pairs that did (no pair that a later scale
# won had a scale-1 hypothesis above 0.15)
SEARCH_STOP_CONFIDENCE = 0.3
# the search settles a pair's orientation at a hypothesis this confident: that scale's other turns are not tried
# and each later scale tries that turn only (the scale is still searched: a 2× magnified pair's scale-1 hypothesis
# reaches 0.23 before the scale-½ winner's 0.27). bench/turn_stop.py: on 48 LEVIR-GM val pairs no hypothesis of the
# exhaustive search whose affine lies beyond the fine stage's capture (16 px) of the true warp reached 0.131,
# rounded up here
SETTLE_CONFIDENCE = 0.14
# at each search scale a pair runs the first of its ranked turns not localized yet, and the next ones only while
# its best hypothesis is below this: the lower-ranked turns rarely win over one that already found the ground.
# bench/turn_stop.py: on the 48 LEVIR-GM val pairs no pair's kept hypothesis changes at 0.06 or above (three at
# 0.05); 0.08 leaves a margin
MORE_BELOW = 0.08
# resolution factor of the full-resolution search's orientation guess (see LorettaModel._search_full): on the 48
# LEVIR-GM val pairs the guess at 0.5 was the finally kept turn as often as the first of the full-resolution
# ranking (32 pairs, all 4 that reached the stop among them); at 0.25 in 28
GUESS_FACTOR = 0.5


class LorettaModel(nn.Module):
    """forward(ref, sensed): images (B, 3, H, W) float in [0, 1], sides multiples of 16 → dict:
    ``logits``/``P`` (B, N_r, N_s + 1), ``warp_coarse`` (B, h, w, 2), ``match_coarse``
    (B, h, w) logits, ``affine`` (B, 2, 3), ``affine_status`` (B,), and unless ``localization_only``:
    ``scales[s]`` for s in 16, 8, 4, 2, 1 with ``warp``/``match`` on the reference grid and ``delta``/
    ``match_aligned`` on the aligned grid, ``warp`` (B, H, W, 2), ``matchability`` (B, H, W) in [0, 1].
    """

    def __init__(self, config: LorettaConfig | None = None, allow_random_backbone: bool = False):
        """``allow_random_backbone``: build a DINOv3 backbone without ``config.backbone_weights`` (random
        weights, for sizing and tests); otherwise missing DINOv3 weights raise AlignerUnavailableError."""
        super().__init__()
        cfg = config or LorettaConfig()
        self.config = cfg
        self.backbone = build_backbone(cfg, allow_random_backbone)
        self.transformer = MultiViewTransformer(
            self.backbone.out_channels,
            cfg.d_model,
            cfg.n_heads,
            cfg.n_context_layers,
            cfg.n_global_layers,
            cfg.mlp_ratio,
            cfg.pos_frequencies,
        )
        self.correlation = GlobalCorrelation(cfg.d_model, cfg.d_corr, cfg.descriptor_prior)
        self.match_embedding = MatchEmbedding(cfg.d_pos, cfg.pos_frequencies)
        self.warp_head = WarpHead(cfg.d_pos, cfg.head_hidden, residual=cfg.coarse_softargmax)
        self.match_head = MatchabilityHead(cfg.d_pos, cfg.head_hidden)
        self.vgg = VGG19Pyramid(cfg.vgg_width, REFINE_SCALES, cfg.normalization)
        self.refiners = nn.ModuleList(
            Refiner(self.vgg.channels[s], r, hid, nb, cfg.refiner_kernel)
            for s, r, hid, nb in zip(REFINE_SCALES, cfg.corr_radii, cfg.refiner_hidden, cfg.refiner_blocks)
        )
        self.consensus_seed = 0  # the seed of the consensus affine's draws: an inference setting, not stored
        self.stage = "joint"
        self.set_stage("joint")

    # ---------------------------------------------------------------- training stages
    def localization_modules(self) -> list[nn.Module]:
        mods = [self.transformer, self.correlation, self.match_embedding, self.warp_head, self.match_head]
        return mods if self.config.backbone_frozen else [self.backbone, *mods]

    def registration_modules(self) -> list[nn.Module]:
        return [self.vgg, self.refiners]

    def set_stage(self, stage: str) -> "LorettaModel":
        """``localization`` (stage 1), ``registration`` (stage 2: localization frozen) or ``joint``. Frozen parts
        get requires_grad=False and stay in eval mode; a pretrained backbone is always frozen."""
        if stage not in STAGES:
            raise InputError(f"unknown training stage {stage!r}", hint=f"one of: {', '.join(STAGES)}")
        self.stage = stage
        train_loc = stage in ("localization", "joint")
        train_reg = stage in ("registration", "joint")
        for p in self.parameters():
            p.requires_grad_(False)
        for mods, flag in ((self.localization_modules(), train_loc), (self.registration_modules(), train_reg)):
            for m in mods:
                for p in m.parameters():
                    p.requires_grad_(flag)
        return self.train(self.training)

    def _frozen_modules(self) -> list[nn.Module]:
        frozen = [] if not self.config.backbone_frozen else [self.backbone]
        if self.stage == "registration":
            frozen += self.localization_modules()
        if self.stage == "localization":
            frozen += self.registration_modules()
        return frozen

    def train(self, mode: bool = True) -> "LorettaModel":
        super().train(mode)
        for m in self._frozen_modules():
            m.eval()
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    # ---------------------------------------------------------------- forward
    def descriptors(
        self, ref: torch.Tensor, sensed: torch.Tensor, bfloat16: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Backbone descriptors (B, C, H/16, W/16) of both images (one batch when their shapes agree; see
        :meth:`_features_batched`)."""
        frozen = self.config.backbone_frozen
        with torch.set_grad_enabled(torch.is_grad_enabled() and not frozen):
            f_r, f_s = self._features_batched([ref, sensed], bfloat16)
        return f_r, f_s

    @staticmethod
    def _check_inputs(ref: torch.Tensor, sensed: torch.Tensor) -> None:
        for name, img in (("ref", ref), ("sensed", sensed)):
            if img.ndim != 4 or img.shape[1] != 3 or img.shape[2] % 16 or img.shape[3] % 16:
                raise InputError(f"{name} must be (B, 3, H, W) with H, W multiples of 16, got {tuple(img.shape)}")
        if ref.shape[0] != sensed.shape[0]:
            raise InputError(f"batch sizes differ: {ref.shape[0]} vs {sensed.shape[0]}")

    def forward(
        self,
        ref: torch.Tensor,
        sensed: torch.Tensor,
        localization_only: bool = False,
        descriptors: tuple[torch.Tensor, torch.Tensor] | None = None,
        bfloat16: bool = False,
    ) -> dict:
        """``descriptors``: the frozen backbone's output for (ref, sensed), precomputed (a feature cache);
        ``bfloat16``: the backbone (unless ``descriptors`` are given) and the Transformer run under bfloat16
        autocast (see :meth:`predict`)."""
        self._check_inputs(ref, sensed)
        if descriptors is None:
            descriptors = self.descriptors(ref, sensed, bfloat16)
        out = self._localize(*descriptors, bfloat16)
        if localization_only:
            return out
        out.update(self._register(ref, sensed, out["affine"], out["match_coarse"]))
        return out

    def _features(self, img: torch.Tensor, bfloat16: bool = False) -> torch.Tensor:
        """Backbone descriptors (B, C, H/16, W/16) float32 of ``img``; ``bfloat16``: computed under bfloat16
        autocast."""
        with record_function(STAGE_BACKBONE), torch.autocast(img.device.type, dtype=torch.bfloat16, enabled=bfloat16):
            return self.backbone(img).float()

    def _features_batched(self, images: list[torch.Tensor], bfloat16: bool = False) -> list[torch.Tensor]:
        """:meth:`_features` of each image, images of one shape in one batch (for small images: per-layer
        overhead dominates there, and a batch of five 256² images costs about three single passes)."""
        out: list[torch.Tensor | None] = [None] * len(images)
        for shape in dict.fromkeys(img.shape for img in images):
            idx = [i for i, img in enumerate(images) if img.shape == shape]
            for i, f in zip(idx, self._features(torch.cat([images[i] for i in idx]), bfloat16).split(shape[0])):
                out[i] = f
        return out

    def _reference_side(self, f_r: torch.Tensor, bfloat16: bool = False) -> torch.Tensor | None:
        """The correlation's left operand for reference descriptors ``f_r`` (B, C, hr, wr), which every localization
        against them shares (``_localize``'s ``reference``), where the reference's tokens do not depend on the
        sensed image's (a model without attention layers); None otherwise."""
        if not self.transformer.views_independent:
            return None
        autocast = torch.autocast(f_r.device.type, dtype=torch.bfloat16, enabled=bfloat16)
        with record_function(STAGE_TRANSFORMER), autocast:
            t_r = self.transformer.view_tokens(f_r, 0)
        with record_function(STAGE_HEADS):
            return self.correlation.reference_operand(t_r.float(), f_r.flatten(2).transpose(1, 2))

    def _localize(
        self,
        f_r: torch.Tensor,
        f_s: torch.Tensor,
        bfloat16: bool = False,
        keep_logits: bool = True,
        reference: torch.Tensor | None = None,
    ) -> dict:
        """The localization branch from backbone descriptors (B, C, hr, wr) and (B, C, hs, ws); ``bfloat16``:
        the Transformer under bfloat16 autocast (its tokens come back float32: correlation, heads and the affine
        locator always run in float32). ``keep_logits`` False (the search, without autograd): the outputs hold
        ``P`` but not the correlation ``logits``, whose memory ``P`` then takes. ``reference``: :meth:`_reference_side`
        of ``f_r``, computed once for several localizations (the same outputs)."""
        cfg = self.config
        b = f_r.shape[0]
        hr, wr = f_r.shape[-2:]
        hs, ws = f_s.shape[-2:]
        autocast = torch.autocast(f_r.device.type, dtype=torch.bfloat16, enabled=bfloat16)
        with record_function(STAGE_TRANSFORMER), autocast:
            if reference is None:
                t_r, t_s = self.transformer(f_r, f_s)
            else:
                t_r, t_s = None, self.transformer.view_tokens(f_s, 1)
        t_r, t_s = None if t_r is None else t_r.float(), t_s.float()
        with record_function(STAGE_HEADS):
            logits, P, warp_c, match_c, best, column_max = self._heads(t_r, t_s, f_r, f_s, keep_logits, reference)
        p = pixel_centers(hr, wr, f_r.device, f_r.dtype).reshape(1, hr * wr, 2).expand(b, -1, -1)
        args = (p, warp_c.reshape(b, -1, 2), match_c.sigmoid().reshape(b, -1))
        limits = (cfg.tau_affine, cfg.tau_affine_fallback, cfg.min_affine_points)
        out = {"P": P, "warp_coarse": warp_c, "match_coarse": match_c, "sensed_tokens_hw": (hs, ws)}
        if logits is not None:
            out["logits"] = logits
        with record_function(STAGE_AFFINE):
            if cfg.robust_affine:  # inliers within 1.5 reference-token widths: the same bar at every search scale
                out["affine"], out["affine_status"], out["consensus"] = locate_affine_robust(
                    *args,
                    3.0 / max(hr, wr),
                    *limits,
                    hypotheses=cfg.consensus_hypotheses,
                    seed=self.consensus_seed,
                    sample_weight=mutual_weight(*best, column_max, cfg.non_mutual_weight),
                )
            else:
                out["affine"], out["affine_status"] = locate_affine(*args, *limits)
        return out

    def _heads(self, t_r, t_s, f_r, f_s, keep_logits: bool = True, reference: torch.Tensor | None = None):
        """Transformer tokens (``t_r`` None where ``reference``, the correlation's left operand, is given) →
        (correlation logits (None unless ``keep_logits`` or autograd records), P, coarse warp (B, hr, wr, 2),
        matchability logits (B, hr, wr), each reference token's best sensed logit and token (values, indices)
        (B, hr·wr), each column's highest logit (B, hs·ws + 1))."""
        cfg = self.config
        b, (hr, wr), (hs, ws) = f_r.shape[0], f_r.shape[-2:], f_s.shape[-2:]
        if cfg.descriptor_prior:
            logits = self.correlation(
                t_r, t_s, f_r.flatten(2).transpose(1, 2), f_s.flatten(2).transpose(1, 2), left=reference
            )
        else:
            logits = self.correlation(t_r, t_s, left=reference)
        best = grid_max(logits[..., :-1], (hs, ws))  # P's row maxima are the logits'
        column_max = logits.amax(dim=1)
        if keep_logits or torch.is_grad_enabled():
            P = logits.softmax(dim=-1)
        else:  # P in the logits' place: a localization's megabytes otherwise come as fresh pages from the system
            P, logits = torch.ops.aten._softmax.out(logits, -1, False, out=logits), None
        E = self.match_embedding(P, (hs, ws))
        warp_c = self.warp_head(E)
        if cfg.coarse_softargmax:
            warp_c = warp_c + local_softargmax(P, (hs, ws), top=best[1])
        warp_c = warp_c.view(b, hr, wr, 2)
        match_c = self.match_head(E).view(b, hr, wr)
        return logits, P, warp_c, match_c, best, column_max

    @torch.no_grad()
    def predict(
        self,
        ref: torch.Tensor,
        sensed: torch.Tensor,
        localization_only: bool = False,
        search_factor: float = 1.0,
        search_turns: int = 4,
        bfloat16: bool = False,
        turns: tuple[int, ...] | None = None,
        scales: tuple[float, ...] | None = None,
        settle_confidence: float | None = None,
        steerer: QuarterTurnSteerer | None = None,
        ref_features: dict | None = None,
        more_below: float | None = None,
        alternatives: int = 0,
    ) -> dict:
        """Inference: :meth:`forward`, plus the orientation and scale search for models trained with
        ``quarter_turns``.

        The localization branch runs on the quarter turns of ``sensed``, at every ``search_scales`` factor
        (normalized coordinates do not depend on the resolution, so a downsampled sensed image yields an affine
        for the original one); per pair the hypothesis with the highest
        :func:`~geoloc.models.loretta.quarter_turns.confidence` is kept and registered against the full-resolution
        turned image, and ``warp``, ``warp_coarse``, every scale's ``warp`` and ``affine`` are mapped back to the
        unturned sensed frame. Extra outputs: ``quarter_turns`` (B,) long, ``search_scale`` (B,),
        ``turn_confidence`` (B, 4·len(search_scales)) in (scale, turn) order, 0 for hypotheses not run,
        ``localizations`` (int) the localization branch's full-resolution passes (a batch counts once).
        ``P`` stays on the kept hypothesis' token grid, and the search's outputs have no ``logits`` (``P`` takes their
        memory).

        ``alternatives`` (with ``localization_only`` and ``search_factor`` 1): ``alternatives`` lists the
        localization outputs of up to that many more hypotheses, the next most confident that ran for every pair,
        in that order, each with its own ``quarter_turns`` and ``search_scale`` (a caller that can check a
        hypothesis, such as the fine stage, may fall back on them; they cost no pass).

        With ``search_factor`` 1, an orientation guess from half-resolution descriptors runs first (see
        :meth:`_search_full`); then at each search scale the turns run in the order of how many mutual nearest
        neighbours their backbone descriptors have with the reference's (:func:`mutual_rate`, a few ms per turn),
        and once every pair has a hypothesis at :data:`SEARCH_STOP_CONFIDENCE` no further hypothesis is tried;
        a hypothesis at ``settle_confidence`` (default :data:`SETTLE_CONFIDENCE`) settles the pair's turn.
        ``search_turns`` < 4 (faster): only the first ``search_turns`` turns of that order run the localization
        branch at each scale; of those not localized yet, the second and later run only while the pair's best
        confidence is below ``more_below`` (default :data:`MORE_BELOW`; 1 or more: always). ``steerer`` (the
        backbone's, geoloc.models.loretta.steerer): the turns are ranked by descriptors steered from one backbone
        pass per scale, and the backbone runs only on the turns that are localized; without it the backbone sees
        every turn.

        ``turns`` / ``scales``: the search tries only these quarter turns of ``sensed`` / these of the
        ``search_scales`` (a caller that knows the orientation or the scale: one turn at one scale is one
        localization pass and two backbone passes, with no guess and no ranking); with ``search_factor`` 1 only.

        ``search_factor`` < 1 (faster): the search runs on both images downsampled by that factor, all four turns
        of each scale in one batch (see :meth:`_search`; ``search_turns`` does not apply), and only the kept
        hypothesis runs again at full resolution; every output but
        ``turn_confidence`` (the search's) is that full-resolution run's, so its confidence is on the same scale
        as with ``search_factor`` 1.

        ``bfloat16``: the backbone and the Transformer run under bfloat16 autocast, everything after them in
        float32 (on a CPU with AMX, XFeat 1.3× and the Transformer 1.7× faster; the backbone's descriptors keep a
        cosine above 0.999 with float32's, but some searches decide otherwise, the cross-band pairs most:
        docs/benchmarks.md).

        ``ref_features`` (models with ``quarter_turns``): a dict that keeps ``ref``'s backbone descriptors (by
        resolution and precision), filled on first use: a caller that passes the same dict with the same ``ref``
        again (one image against several others) gets the same outputs without running the backbone on ``ref``
        again.
        """
        if not self.config.quarter_turns:
            return self.forward(ref, sensed, localization_only, bfloat16=bfloat16)
        if not 0 < search_factor <= 1:
            raise InputError(f"search_factor must be in (0, 1], got {search_factor}")
        if search_turns not in (1, 2, 3, 4):
            raise InputError(f"search_turns must be 1 to 4, got {search_turns}")
        self._check_inputs(ref, sensed)
        allowed = self._hypotheses(turns, scales, search_factor)
        scales = self.config.search_scales
        f_r = self._ref_features(ref, 1.0, bfloat16, ref_features)  # once for all hypotheses
        if search_factor == 1:
            more = MORE_BELOW if more_below is None else more_below
            more = math.inf if more >= 1 else more  # 1 or more: every ranked turn (a confidence is not bounded by 1)
            conf, runs, ran = self._search_full(
                ref, f_r, sensed, search_turns, bfloat16, *allowed, settle_confidence, steerer, ref_features, more
            )
            best = conf.masked_fill(~ran, -1.0).argmax(dim=1)
        else:
            conf = self._search(
                self._ref_features(ref, search_factor, bfloat16, ref_features), sensed, search_factor, bfloat16
            )
            best = conf.argmax(dim=1)
            runs = {
                h: self._localize(
                    f_r,
                    self._features(_rescale(turn_image(sensed, h % 4), scales[h // 4]), bfloat16),
                    bfloat16,
                    keep_logits=False,
                )
                for h in set(best.tolist())
            }
        out = self._kept(runs, best, ref, sensed, localization_only)
        out.update(turn_confidence=conf, localizations=len(runs))
        if alternatives and localization_only and search_factor == 1:
            tried = conf.masked_fill(~ran, -1.0)
            order = torch.sort(tried, dim=1, descending=True, stable=True).indices[:, 1 : 1 + alternatives]
            out["alternatives"] = [
                self._kept(runs, order[:, j], ref, sensed, True)
                for j in range(order.shape[1])
                if bool((tried.gather(1, order[:, j : j + 1]) >= 0).all())
            ]
        return out

    def _kept(self, runs: dict, kept: torch.Tensor, ref, sensed, localization_only: bool) -> dict:
        """The outputs of hypothesis ``kept`` (B,) of each pair (``runs``: {hypothesis: localization outputs}),
        registered unless ``localization_only``, mapped back to the unturned sensed frame, with ``quarter_turns``
        and ``search_scale``."""
        items = []
        for i, h in enumerate(kept.tolist()):
            k = h % 4
            o = {key: (v[i : i + 1] if torch.is_tensor(v) else v) for key, v in runs[h].items()}
            if not localization_only:
                o.update(
                    self._register(ref[i : i + 1], turn_image(sensed[i : i + 1], k), o["affine"], o["match_coarse"])
                )
            items.append(_unturn(o, k))
        out = {
            key: (_cat([it[key] for it in items]) if torch.is_tensor(items[0][key]) else items[0][key])
            for key in items[0]
            if key != "scales"
        }
        if not localization_only:
            out["scales"] = {
                s: {key: _cat([it["scales"][s][key] for it in items]) for key in items[0]["scales"][s]}
                for s in items[0]["scales"]
            }
        scales = self.config.search_scales
        out.update(quarter_turns=kept % 4, search_scale=torch.tensor([scales[h // 4] for h in kept.tolist()]))
        return out

    def _ref_features(self, ref: torch.Tensor, factor: float, bfloat16: bool, kept: dict | None) -> torch.Tensor:
        """:meth:`_features` of ``ref`` resized by ``factor`` (:func:`_rescale`), from ``kept`` (``predict``'s
        ``ref_features``) where it holds them, stored there otherwise."""
        key = (factor, bfloat16)
        if kept is not None and key in kept:
            return kept[key]
        f = self._features(_rescale(ref, factor), bfloat16)
        if kept is not None:
            kept[key] = f
        return f

    def _hypotheses(
        self, turns: tuple[int, ...] | None, scales: tuple[float, ...] | None, search_factor: float
    ) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """``predict``'s ``turns`` and ``scales`` → (the quarter turns, the indices of ``search_scales``) the search
        may try; InputError for values it does not search."""
        every = self.config.search_scales
        if (turns is not None or scales is not None) and search_factor != 1:
            raise InputError("turns and scales restrict the full-resolution search: search_factor must be 1")
        if turns is not None and (not turns or any(int(k) != k or not 0 <= k < 4 for k in turns)):
            raise InputError(f"turns must be quarter turns 0 to 3, got {turns!r}")
        if scales is not None and (not scales or any(s not in every for s in scales)):
            raise InputError(f"scales must be among the model's search scales {every}, got {scales!r}")
        ks = tuple(dict.fromkeys(int(k) for k in turns)) if turns is not None else (0, 1, 2, 3)
        levels = tuple(i for i, s in enumerate(every) if scales is None or s in scales)
        return ks, levels

    def _search_full(
        self,
        ref: torch.Tensor,
        f_r: torch.Tensor,
        sensed: torch.Tensor,
        turns: int,
        bfloat16: bool = False,
        allowed: tuple[int, ...] = (0, 1, 2, 3),
        levels: tuple[int, ...] | None = None,
        settle: float | None = None,
        steerer: QuarterTurnSteerer | None = None,
        ref_features: dict | None = None,
        more_below: float = math.inf,
    ) -> tuple[torch.Tensor, dict, torch.Tensor]:
        """The search at full resolution → (confidences (B, 4·S), {hypothesis: localization outputs}, which
        hypotheses ran for each pair (B, 4·S) bool).

        First each pair's orientation guess runs alone: the turn whose descriptors at :data:`GUESS_FACTOR` of the
        first search scale have the highest :func:`mutual_rate` with the reference's at that factor (the five
        half-resolution images in one batch cost about one full-resolution pass). If it does not reach
        :data:`SEARCH_STOP_CONFIDENCE` for every pair, per scale each pair's ``turns`` turns with the highest
        full-resolution :func:`mutual_rate` run in that order (hypotheses that already ran are reused), and the
        search stops as soon as every pair has a hypothesis at the stop. A pair's hypothesis at ``settle``
        (default :data:`SETTLE_CONFIDENCE`) settles its turn: no other turn runs for it, and each later scale runs
        that turn only (no ranking). A turn that any pair of the batch needs runs for the whole batch, but counts
        only for the pairs that needed it. Backbone passes are computed when first needed, once. With a
        ``steerer`` a scale's ranking costs no backbone pass: the turns the backbone has not run on at that scale are
        ranked by descriptors steered from the first one it ran on, and since a turn it ran on would outrank
        steered ones by their error alone, the turns already localized at that scale are not ranked: ``turns`` of
        the others run after them. At each scale a pair runs its second and later ranked turns not localized yet
        only while its best confidence is below ``more_below`` (default: always). ``allowed`` (quarter turns) and
        ``levels`` (indices of ``search_scales``, default all) bound the search; one allowed
        turn is settled from the start: it runs at each level in turn, until the stop. ``ref_features``: as
        in :meth:`predict` (the guess batch then holds only the sensed turns where it has the reference's)."""
        b = sensed.shape[0]
        scales = self.config.search_scales
        levels = tuple(range(len(scales))) if levels is None else levels
        settle = SETTLE_CONFIDENCE if settle is None else settle
        conf = torch.zeros(b, 4 * len(scales), dtype=f_r.dtype, device=f_r.device)
        ran = torch.zeros(b, 4 * len(scales), dtype=torch.bool, device=f_r.device)
        runs, images, feats, steered = {}, {}, {}, {}

        def feat(factor: float, k: int) -> torch.Tensor:
            if (factor, k) not in feats:
                if factor not in images:
                    images[factor] = self._backbone_input(_rescale(sensed, factor))
                feats[factor, k] = self._features(turn_image(images[factor], k), bfloat16)
            return feats[factor, k]

        def ranked_feat(factor: float, k: int) -> torch.Tensor:
            """Descriptors to rank turn k by: the backbone's where it ran on that turn (or no ``steerer``), else
            steered from a turn it ran on at this factor (the first it ran on: the orientation guess)."""
            if steerer is None or (factor, k) in feats:
                return feat(factor, k)
            if (factor, k) not in steered:
                j = next((j for f, j in feats if f == factor), k)
                steered[factor, k] = steerer(feat(factor, j), k - j)
            return steered[factor, k]

        settled = torch.full((b,), allowed[0] if len(allowed) == 1 else -1, dtype=torch.long, device=f_r.device)
        reference = self._reference_side(f_r, bfloat16)  # the reference's part of every localization, once

        def run(i: int, k: int, use: torch.Tensor) -> None:
            h = 4 * i + k
            if h not in runs:
                runs[h] = self._localize(f_r, feat(scales[i], k), bfloat16, keep_logits=False, reference=reference)
            conf[:, h] = torch.where(use, confidence(runs[h]).to(conf.dtype), conf[:, h])
            ran[:, h] |= use
            settled[use & (settled < 0) & (conf[:, h] >= settle)] = k

        def stopped() -> bool:
            return bool((conf.max(dim=1).values >= SEARCH_STOP_CONFIDENCE).all())

        if (settled < 0).any():
            small = scales[levels[0]] * GUESS_FACTOR
            images[small] = self._backbone_input(_rescale(sensed, small))
            key = (GUESS_FACTOR, bfloat16)
            turns_small = [turn_image(images[small], k) for k in allowed]
            if ref_features is not None and key in ref_features:
                g_r, turned = ref_features[key], self._features_batched(turns_small, bfloat16)
            else:
                small_ref = self._backbone_input(_rescale(ref, GUESS_FACTOR))
                g_r, *turned = self._features_batched([small_ref] + turns_small, bfloat16)
                if ref_features is not None:
                    ref_features[key] = g_r
            feats.update(((small, k), g) for k, g in zip(allowed, turned))
            unit_g = unit_descriptors(g_r)
            guess = torch.tensor(allowed, device=f_r.device)[
                torch.stack([mutual_rate(g_r, g, unit_g) for g in turned], 1).argmax(1)
            ]
            for k in sorted(set(guess.tolist())):
                run(levels[0], k, guess == k)
            if stopped():
                return conf, runs, ran
        ranked = min(turns, len(allowed))
        unit_r = unit_descriptors(f_r)  # the reference's part of every rate below, once (none past a stopped guess)
        for i in levels:
            for k in sorted(set(settled[settled >= 0].tolist())):
                run(i, k, settled == k)
            if stopped():
                return conf, runs, ran
            if bool((settled >= 0).all()):
                continue
            # with a steerer, a turn already localized here was ranked on the backbone's own descriptors, which
            # outrank steered ones by the steering error alone: it keeps its place (no rate needed), and `turns` of
            # the others are ranked
            done = ran[:, [4 * i + k for k in allowed]] & (steerer is not None)
            inf = torch.full((b,), float("inf"), dtype=f_r.dtype, device=f_r.device)
            rate = torch.stack(
                [
                    inf if bool(done[:, j].all()) else mutual_rate(f_r, ranked_feat(scales[i], k), unit_r).to(inf.dtype)
                    for j, k in enumerate(allowed)
                ],
                dim=1,
            ).masked_fill(done, float("inf"))  # (B, turns)
            ranked_here = min(ranked + int(done.sum(dim=1).max()), len(allowed))
            order = torch.tensor(allowed, device=f_r.device)[
                torch.sort(rate, dim=1, descending=True, stable=True).indices[:, :ranked_here]
            ]
            fresh = torch.zeros(b, dtype=torch.bool, device=f_r.device)  # a pair has localized a new turn here
            for rank in range(ranked_here):
                need = (settled < 0) & (~fresh | (conf.max(dim=1).values < more_below))
                new = need & ~ran.gather(1, 4 * i + order[:, rank : rank + 1])[:, 0]
                for k in sorted(set(order[need, rank].tolist())):
                    run(i, k, (order[:, rank] == k) & need)
                fresh |= new
                if stopped():
                    return conf, runs, ran
        return conf, runs, ran

    def _backbone_input(self, img: torch.Tensor) -> torch.Tensor:
        """What the backbone needs of images (B, 3, H, W) that the search turns: their channel mean (B, 1, H, W)
        where the backbone sees nothing else (XFeat), so that each turn moves a third of the pixels; else ``img``."""
        return channel_mean(img) if getattr(self.backbone, "channel_mean_input", False) else img

    def _search(self, f_ref: torch.Tensor, sensed: torch.Tensor, factor: float, bfloat16: bool = False) -> torch.Tensor:
        """Confidences (B, 4·len(search_scales)) of every (search scale, quarter turn) hypothesis against the
        reference descriptors ``f_ref`` of the reference downsampled by ``factor``: each scale's sensed image is
        resized once, then turned; turns of one shape share a batch. Once every pair has a hypothesis at
        :data:`SEARCH_STOP_CONFIDENCE`, the remaining scales are not tried (confidence 0)."""
        b = sensed.shape[0]
        conf = torch.zeros(b, 4 * len(self.config.search_scales), dtype=f_ref.dtype, device=f_ref.device)
        for i, f in enumerate(self.config.search_scales):
            small = _rescale(sensed, f * factor)
            turned = [turn_image(small, k) for k in range(4)]
            for ks in ((0, 1, 2, 3),) if turned[0].shape == turned[1].shape else ((0, 2), (1, 3)):
                out = self._localize(
                    f_ref.repeat(len(ks), 1, 1, 1),
                    self._features(torch.cat([turned[k] for k in ks]), bfloat16),
                    bfloat16,
                    keep_logits=False,
                )
                for j, k in enumerate(ks):
                    conf[:, 4 * i + k] = confidence(out)[j * b : (j + 1) * b]
            if bool((conf.max(dim=1).values >= SEARCH_STOP_CONFIDENCE).all()):
                break
        return conf

    def _register(self, ref, sensed, A, match_c) -> dict:
        H, W = sensed.shape[-2:]
        ref_aligned = affine_backward_warp(ref, A, (H, W))
        mc_aligned = affine_backward_warp(match_c.sigmoid()[:, None], A, (H // 16, W // 16))
        m = torch.logit(mc_aligned.clamp(1e-4, 1 - 1e-4))
        feats = self.vgg(torch.cat([ref_aligned, sensed]))
        delta = torch.zeros(ref.shape[0], 2, H // 16, W // 16, device=ref.device, dtype=ref.dtype)
        aligned = {}
        for s, refiner in zip(REFINE_SCALES, self.refiners):
            hw = (H // s, W // s)
            delta, m = resize(delta, hw, "bilinear"), resize(m, hw, "nearest")
            f_a, f_s = feats[s].chunk(2)
            delta, m = refiner(f_a, f_s, delta, m)
            aligned[s] = (delta, m)
        for s in UPSAMPLED_SCALES:  # no learned blocks past 1/4
            hw = (H // s, W // s)
            aligned[s] = (resize(delta, hw, "bilinear"), resize(m, hw, "nearest"))
        scales = {}
        Hr, Wr = ref.shape[-2:]
        for s, (d, mm) in aligned.items():
            scales[s] = self._compose(A, d, mm, (Hr // s, Wr // s))
        return {
            "scales": scales,
            "warp": scales[1]["warp"],
            "matchability": scales[1]["match"].sigmoid(),
            "ref_aligned": ref_aligned,
        }

    @staticmethod
    def _compose(A, delta, m, ref_hw) -> dict:
        """W(p) = p^A + ΔW(p^A), M(p) = M(p^A) on the reference grid ``ref_hw``, p^A = A p̃."""
        h, w = ref_hw
        pA = apply_affine(A, pixel_centers(h, w, delta.device, delta.dtype).expand(A.shape[0], h, w, 2))
        d = sample(delta, pA, padding="border").permute(0, 2, 3, 1)
        mm = sample(m, pA, padding="border")[:, 0]
        mm = torch.where(inside(pA), mm, torch.full_like(mm, NO_MATCH_LOGIT))
        return {"warp": pA + d, "match": mm, "delta": delta.permute(0, 2, 3, 1), "match_aligned": m[:, 0]}

    # ---------------------------------------------------------------- loss
    def loss(
        self, outputs: dict, targets: dict, stage: str | None = None, lambda_cls: float = LAMBDA_CLS
    ) -> tuple[torch.Tensor, dict]:
        """(total, parts) for ``stage`` (default: the current :meth:`set_stage`)."""
        return loretta_loss(outputs, targets, stage or self.stage, lambda_cls)


def mutual_weight(
    values: torch.Tensor, best_s: torch.Tensor, column_max: torch.Tensor, non_mutual: float
) -> torch.Tensor:
    """(B, N_r) 1 where reference token i and its best sensed token j are each other's best match in the
    correlation logits (B, N_r, N_s + 1), ``non_mutual`` elsewhere: ``values``, ``best_s`` (B, N_r) each row's best
    logit and its column (the no-match column left out), ``column_max`` (B, ≥ N_s) each column's highest logit.

    A sensed image that covers a small part of the reference (large scale change) leaves most reference tokens
    without a true match; their row-wise best matches are noise, and the mutual check removes most of them."""
    return torch.where(_mutual(values, best_s, column_max), 1.0, non_mutual).to(values.dtype)


def unit_descriptors(f: torch.Tensor) -> torch.Tensor:
    """Descriptors (B, C, h, w) → (B, C, h·w), each token's descriptor of unit length."""
    with record_function(STAGE_RATE):
        return torch.nn.functional.normalize(f.flatten(2), dim=1)


def mutual_rate(f_ref: torch.Tensor, f_sen: torch.Tensor, unit_ref: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) share of the reference tokens whose best match by cosine of the backbone descriptors (B, C, h, w) is
    mutual (``unit_ref``: :func:`unit_descriptors` of ``f_ref``, where a caller rates several images against it).
    A sensed image turned the wrong way has far fewer of them: on the 48 LEVIR-GM val pairs, the two turns with the
    highest rate at each search scale held the full search's winner in 44, and in all 37 that the full search
    oriented correctly."""
    with record_function(STAGE_RATE):
        a = unit_descriptors(f_ref) if unit_ref is None else unit_ref  # (B, C, N_r)
        b = unit_descriptors(f_sen)  # (B, C, N_s)
        cos = matmul_nt(a.transpose(1, 2), b.transpose(1, 2))
        return _mutual(*grid_max(cos, f_sen.shape[-2:]), cos.amax(dim=1)).float().mean(dim=1)


def _mutual(values: torch.Tensor, best_s: torch.Tensor, column_max: torch.Tensor) -> torch.Tensor:
    """(B, N_r) bool: reference token i's best score ``values`` (B, N_r), at sensed token ``best_s`` (B, N_r), is
    also that token's best over all reference tokens (``column_max`` (B, ≥ N_s): each sensed token's highest
    score); of several tokens that tie for a sensed token's best (flat or nodata areas), only the first is
    mutual, as a column argmax would have it. Comparing values needs no column argmax, which costs ten times a
    column maximum on the CPU."""
    rows = torch.arange(best_s.shape[1], device=best_s.device).expand_as(best_s)
    candidate = values >= torch.gather(column_max, 1, best_s)
    first = torch.full_like(column_max, best_s.shape[1], dtype=torch.long).scatter_reduce(
        1, best_s, torch.where(candidate, rows, best_s.shape[1]), reduce="amin"
    )
    return candidate & (torch.gather(first, 1, best_s) == rows)


def _cat(parts: list[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(parts)``, without the copy for one part (a pair's correlation is megabytes)."""
    return parts[0] if len(parts) == 1 else torch.cat(parts)


def _rescale(img: torch.Tensor, factor: float) -> torch.Tensor:
    """``img`` resized by ``factor`` (antialiased), sides rounded to multiples of 16 (at least 32)."""
    if factor == 1:
        return img
    h, w = (max(32, round(n * factor / 16) * 16) for n in img.shape[-2:])
    return torch.nn.functional.interpolate(img, (h, w), mode="bilinear", antialias=True, align_corners=False)


def _unturn(out: dict, k: int) -> dict:
    """Outputs computed against the sensed image turned by k quarter turns → the unturned sensed frame."""
    if k % 4 == 0:
        return out
    out = dict(out, warp_coarse=turn_points(out["warp_coarse"], -k), affine=turn_affine(out["affine"], -k))
    if "scales" in out:
        out["scales"] = {s: dict(v, warp=turn_points(v["warp"], -k)) for s, v in out["scales"].items()}
        out["warp"] = out["scales"][1]["warp"]
    return out
