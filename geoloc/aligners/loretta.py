"""The ``loretta`` dense aligner: the LoRetta model (geoloc.models.loretta) behind the aligner contract.

Role mapping: our *query* is the paper's reference image R and our *reference* (satellite crop) its sensed image S,
so the model's warp on R's grid is directly our warp on the query grid (query pixel → reference pixel).
Both images are resized to ``input_size`` (default 512×512) for the model; every output is mapped back to each
image's own pixel frame (pixel-centre convention).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np

from geoloc.aligners.base import Aligner, Availability, Correspondences
from geoloc.aligners.registry import resolve_device
from geoloc.config.frozen import FrozenConfig
from geoloc.errors import ConfigError, GeolocError
from geoloc.weights import EXTRA_HINT, weights_path

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
# the shipped models, by name (``weights = "loretta-s"``); both run on XFeat features
SHIPPED = {name: DATA_DIR / f"{name}.pt" for name in ("loretta-xs", "loretta-s")}
# per backbone: the default is loretta-xs; a loretta-l checkpoint (DINOv3) is looked for beside it
DEFAULT_WEIGHTS = {"xfeat": SHIPPED["loretta-xs"], "dinov3-vitl16": DATA_DIR / "loretta-l.pt"}
# quarter-turn steerers by backbone (geoloc.models.loretta.steerer; written by `geoloc fit-steerer`)
STEERERS = {"xfeat": DATA_DIR / "xfeat-steerer.pt"}
SAMPLINGS = ("matchability", "uniform")
REGISTRATIONS = ("fine", "learned", "learned+fine")
PRECISIONS = ("float32", "bfloat16")
RUNTIMES = ("auto", "torch", "onnx", "openvino")


@dataclasses.dataclass(frozen=True)
class LorettaAlignerConfig(FrozenConfig):
    """``weights``: checkpoint path, or the name of a shipped model (``loretta-xs``, the default, or
    ``loretta-s``: geoloc/data/NAME.pt; loretta-l.pt there for the DINOv3 backbone);
    ``backbone``: the backbone the checkpoint must use (None: whatever it holds; ``compact`` has no default
    checkpoint, so it needs ``weights``); ``backbone_weights``: DINOv3
    weights file for loretta-l checkpoints; ``input_size``: (width, height) or one side, multiples of 16;
    ``num_samples``: correspondences drawn; ``sampling``: ``matchability`` (probability ∝ matchability above
    ``min_matchability``) or ``uniform`` (ablation: uniform over valid pixels); ``seed``: the seed of the
    aligner's random draws, the correspondences sampled and the consensus affine's triples (a benchmark that
    compares settings should average over a few seeds: the seed alone moves the AUC of 60 LEVIR-GM pairs by about
    1, and did by 4 with the former 2,048 consensus draws, docs/benchmarks.md);
    ``threads``: torch CPU threads during a call (restored after; None leaves torch's setting — on a busy machine
    1 is much faster than fighting other processes); ``registration``: what turns the localization affine into
    the dense warp: ``fine`` (the correlation fine stage, geoloc.models.loretta.fine; the model's refiners do not
    run), ``learned`` (the model's refiners) or ``learned+fine``; where the fine stage finds too few consistent
    patches the unrefined warp and the model's matchability are kept; ``search_factor``: resolution factor of the
    quarter-turn and scale search (only the winner runs again at ``input_size``; 1, the default, searches at full
    resolution: at 0.5 a sensed image zoomed in 2× leaves 8×8 tokens and such pairs are lost); ``search_turns``:
    quarter turns per search scale that run the localization in the full-resolution search, those whose
    descriptors have the most mutual nearest neighbours with the reference's (4: all; see
    ``LorettaModel.predict``); ``steer_turns``: that order comes from one backbone pass per search scale, the
    other turns' descriptors predicted by the backbone's quarter-turn steerer (``STEERERS``; the backbone then
    runs only on the turns that are localized, and ``search_turns`` counts the turns beyond those already
    localized at that scale); false, or a backbone without a steerer: the backbone runs on every turn;
    ``settle_confidence``: the pair confidence at which that search settles a pair's
    turn (the other turns are not tried; None: the model's ``SETTLE_CONFIDENCE``, from bench/turn_stop.py; 1:
    never); ``search_more_below``: at each search scale a pair localizes the first of its ranked turns not localized
    yet, and the next ones only while its best confidence is below this (None: the model's ``MORE_BELOW``, from
    bench/turn_stop.py; 1: always); ``precision``: ``float32`` (default) or ``bfloat16``: the backbone in
    bfloat16 (on OpenVINO its CPU plugin's inference precision, on torch autocast) and the Transformer under bfloat16
    autocast, everything after them in float32; faster where the CPU computes bfloat16 (AVX-512 BF16 or AMX: XFeat
    2.4× on OpenVINO), but the search's decisions move with the descriptors, and the cross-band pairs lose the most
    (docs/benchmarks.md); ``runtime``: where the backbone runs: ``onnx`` (CPU only, the ``onnx`` extra) on ONNX
    Runtime, in float32 whatever ``precision`` says, ``openvino`` (CPU only, the ``openvino`` extra) on OpenVINO,
    both on the backbone's ONNX export, made once per input size in the user cache
    (geoloc.models.loretta.onnx_runtime), ``torch`` on torch; ``auto`` (default): on the CPU OpenVINO where it is
    installed (in float32 XFeat 1.2× faster than on ONNX Runtime, with the same descriptors within 1e-6), else in
    float32 ONNX Runtime where it is installed (1.3× faster than torch), torch anywhere else; ``kept_queries``: the
    query images whose backbone descriptors the aligner keeps, so that one that comes again (a photo against each
    of its candidates, a frame through the loretta entries of a cascade) skips the backbone's passes on it, with
    the same outputs (0: none kept, every call costs what a query seen once costs);
    ``consensus_hypotheses``: the minimal triples the consensus affine draws per localization (in place of the
    checkpoint's, which is what its training validated with): at a low inlier share few triples are all inliers,
    and more draws find the right affine more reliably (4096 against the shipped models' 2048: docs/benchmarks.md,
    "The consensus affine's draws"); ``fine_candidates`` (``registration = "fine"``, searched pairs): how many of
    the search's most confident hypotheses the fine stage may refine, in order of confidence, until one refines
    (``timing["fine_candidate"]``: which one it refined, 0 the most confident; none refines: the most confident,
    unrefined); 1, the default, refines that one only. 2 or 3 are more accurate and slower: the fine stage refines
    a warp only where enough patches agree with one homography, which the right hypothesis gives and a wrong one
    seldom does, but each candidate it cannot refine costs a failed attempt (docs/benchmarks.md, "The fine stage
    as the search's check")."""

    weights: str | None = None
    backbone: str | None = None
    backbone_weights: str | None = None
    input_size: tuple | int = (512, 512)
    num_samples: int = 5000
    sampling: str = "matchability"
    min_matchability: float = 0.1
    seed: int = 0
    threads: int | None = None
    registration: str = "fine"
    search_factor: float = 1.0
    search_turns: int = 2
    steer_turns: bool = True
    settle_confidence: float | None = None
    search_more_below: float | None = None
    precision: str = "float32"
    runtime: str = "auto"
    kept_queries: int = 4
    consensus_hypotheses: int = 4096
    fine_candidates: int = 1

    def __post_init__(self):
        size = (self.input_size,) * 2 if isinstance(self.input_size, int) else tuple(self.input_size)
        if len(size) != 2 or any(int(s) != s or s < 16 or s % 16 for s in size):
            raise ConfigError(f"input_size must be one or two multiples of 16, got {self.input_size!r}")
        object.__setattr__(self, "input_size", (int(size[0]), int(size[1])))
        if self.sampling not in SAMPLINGS:
            raise ConfigError(f"unknown sampling {self.sampling!r}", hint=f"one of: {', '.join(SAMPLINGS)}")
        if self.registration not in REGISTRATIONS:
            raise ConfigError(f"unknown registration {self.registration!r}", hint=f"one of: {', '.join(REGISTRATIONS)}")
        if not 0 < self.search_factor <= 1:
            raise ConfigError(f"search_factor must be in (0, 1], got {self.search_factor}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"unknown precision {self.precision!r}", hint=f"one of: {', '.join(PRECISIONS)}")
        if self.runtime not in RUNTIMES:
            raise ConfigError(f"unknown runtime {self.runtime!r}", hint=f"one of: {', '.join(RUNTIMES)}")
        if self.search_turns not in (1, 2, 3, 4):
            raise ConfigError(f"search_turns must be 1 to 4, got {self.search_turns}")
        if self.settle_confidence is not None and not 0 < self.settle_confidence <= 1:
            raise ConfigError(f"settle_confidence must be in (0, 1], got {self.settle_confidence}")
        if self.search_more_below is not None and not 0 < self.search_more_below <= 1:
            raise ConfigError(f"search_more_below must be in (0, 1], got {self.search_more_below}")
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"threads must be positive, got {self.threads}")
        if self.num_samples < 1:
            raise ConfigError(f"num_samples must be positive, got {self.num_samples}")
        if self.kept_queries < 0:
            raise ConfigError(f"kept_queries must be 0 or more, got {self.kept_queries}")
        if self.consensus_hypotheses < 1:
            raise ConfigError(f"consensus_hypotheses must be positive, got {self.consensus_hypotheses}")
        if self.fine_candidates < 1:
            raise ConfigError(f"fine_candidates must be positive, got {self.fine_candidates}")
        from geoloc.models.loretta.config import BACKBONES

        if self.backbone is not None and self.backbone not in BACKBONES:
            raise ConfigError(f"unknown LoRetta backbone {self.backbone!r}", hint=f"one of: {', '.join(BACKBONES)}")
        if self.backbone is not None and self.backbone not in DEFAULT_WEIGHTS and not self.weights:
            raise ConfigError(f"no default checkpoint for the {self.backbone} backbone", hint="pass weights=PATH")

    @property
    def weights_path(self) -> Path:
        if self.weights in SHIPPED:
            return SHIPPED[self.weights]
        if self.weights:
            return Path(self.weights).expanduser()
        return DEFAULT_WEIGHTS[self.backbone or "xfeat"]


def _to_tensor(img: np.ndarray, size: tuple[int, int]):
    """uint8 (H, W) or (H, W, 3) → (1, 3, h, w) float in [0, 1] at ``size`` = (w, h)."""
    import cv2
    import torch

    rgb = np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img
    if (rgb.shape[1], rgb.shape[0]) != size:
        shrinking = size[0] < rgb.shape[1] and size[1] < rgb.shape[0]
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0


def _norm_to_px(xy: np.ndarray, w: int, h: int) -> np.ndarray:
    return np.stack([(xy[..., 0] + 1) * (w / 2) - 0.5, (xy[..., 1] + 1) * (h / 2) - 0.5], axis=-1)


def affine_to_pixels(A: np.ndarray, query_size: tuple[int, int], ref_size: tuple[int, int]) -> np.ndarray:
    """Normalized query → normalized reference affine (2, 3) → query pixel → reference pixel affine (2, 3)."""
    (wq, hq), (wr, hr) = query_size, ref_size
    to_norm = np.array([[2 / wq, 0, 1 / wq - 1], [0, 2 / hq, 1 / hq - 1], [0, 0, 1]])
    to_px = np.array([[wr / 2, 0, wr / 2 - 0.5], [0, hr / 2, hr / 2 - 0.5], [0, 0, 1]])
    return (to_px @ np.vstack([A, [0, 0, 1]]) @ to_norm)[:2]


def _affine_warp(A: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w, 2) normalized reference coordinates of the model-grid pixel centres under the normalized affine A."""
    import cv2

    w, h = size
    grid = np.empty((h, w, 2), np.float32)
    grid[..., 0], grid[..., 1] = (2 * np.arange(w) + 1) / w - 1, ((2 * np.arange(h) + 1) / h - 1)[:, None]
    return cv2.transform(grid, A)


def _localized(out: dict, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The localization's affine warp on the model grid ``size`` (w, h) and its coarse matchability there."""
    warp_n = _affine_warp(out["affine"][0].double().cpu().numpy(), size)
    return warp_n, _coarse_matchability(out, warp_n)


def _coarse_matchability(out: dict, warp_n: np.ndarray) -> np.ndarray:
    """The localization branch's matchability (1/16 grid) on the model grid of ``warp_n`` (h, w, 2), 0 where that
    warp leaves the reference."""
    import cv2

    mc = out["match_coarse"][0].sigmoid().float().cpu().numpy()
    match = cv2.resize(mc, warp_n.shape[1::-1], interpolation=cv2.INTER_LINEAR)
    # both coordinates in [−1, 1] (NaN: outside); a per-pixel reduction over the last axis is ten times slower
    match[cv2.inRange(np.asarray(warp_n, np.float32), (-1.0, -1.0), (1.0, 1.0)) == 0] = 0
    return match


def _fine_stage(q, r, qmask, rmask, levels):
    """The fine stage (its ``levels``) on the model-grid images (tensors (1, 3, h, w) in [0, 1]) with the images'
    masks → ``refine(warp_n, match)``: from a normalized warp and its matchability → (warp_n, matchability, ok),
    the inputs unchanged where it fails; the gray images and masks are made once, for every warp refined."""
    import cv2

    from geoloc.models.loretta.backbones import channel_mean
    from geoloc.models.loretta.fine import refine_warp
    from geoloc.models.loretta.warp import normalized_to_pixels, pixels_to_normalized

    (h, w), (hs, ws) = q.shape[-2:], r.shape[-2:]

    def grid(mask, w_, h_):
        m = mask.astype(np.float32)
        return m.astype(bool) if m.shape == (h_, w_) else cv2.resize(m, (w_, h_), interpolation=cv2.INTER_AREA) > 0.999

    # the channel mean × 255, summed in torch: numpy's sum over the channels of these channels-last views is fifteen
    # times slower
    gray = [(channel_mean(t.float())[0, 0] * 255).cpu().numpy() for t in (q, r)]
    masks = grid(qmask, w, h), grid(rmask, ws, hs)

    def refine(warp_n, match):
        res = refine_warp(gray[0], gray[1], normalized_to_pixels(warp_n, ws, hs), *masks, levels)
        if not res.ok:
            return warp_n, match, False
        return pixels_to_normalized(res.warp, ws, hs).astype(np.float32), res.matchability, True

    return refine


class _KeptDescriptors:
    """The model's descriptors of the last ``size`` query images (``LorettaModel.predict``'s ``ref_features``),
    found again by the image's content; shared by an aligner and the copies that ``at_known_pose`` makes of it."""

    def __init__(self, size: int):
        self.size = size
        self._lock = threading.Lock()
        self._entries: list[tuple[np.ndarray, dict]] = []  # the most recent first

    def get(self, image: np.ndarray) -> dict | None:
        """The descriptors kept for ``image`` (empty for an image not seen lately: the model fills it; None when
        nothing is kept)."""
        if not self.size:
            return None
        with self._lock:
            for i, (seen, kept) in enumerate(self._entries):
                if seen.shape == image.shape and seen.dtype == image.dtype and np.array_equal(seen, image):
                    self._entries.insert(0, self._entries.pop(i))
                    return kept
            kept = {}
            self._entries = [(image.copy(), kept)] + self._entries[: self.size - 1]
            return kept


def _lookup(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """mask (H, W) bool at points (N, 2); False outside the image."""
    h, w = mask.shape
    c = np.rint(xy).astype(np.int64)
    ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    if mask.all():  # no lookups: scattered reads into a megapixel mask cost more than this check
        return ok
    out = np.zeros(len(xy), bool)
    out[ok] = mask[c[ok, 1], c[ok, 0]]
    return out


class LorettaAligner(Aligner):
    """Dense LoRetta matching; see the module docstring."""

    name = "loretta"
    kind = "dense"
    Config = LorettaAlignerConfig
    #: The orientation and scale a caller knows (:meth:`at_known_pose`): (degrees, search scales) or None.
    known: tuple[float, tuple[float, ...] | None] | None = None

    @classmethod
    def availability(cls, config: LorettaAlignerConfig | None = None) -> Availability:
        cfg = config or LorettaAlignerConfig()
        path = cfg.weights_path
        if not path.is_file():
            return Availability(False, f"weights not found at {path}; train with `geoloc train` or pass weights=PATH")
        from geoloc.models.loretta.checkpoint import read_checkpoint

        try:
            backbone = read_checkpoint(path)["config"].get("backbone")
        except GeolocError as exc:
            return Availability(False, exc.message)
        if cfg.runtime in ("onnx", "openvino"):
            from geoloc.models.loretta.onnx_runtime import require_onnxruntime
            from geoloc.models.loretta.openvino_runtime import require_openvino

            try:
                (require_onnxruntime if cfg.runtime == "onnx" else require_openvino)()
            except GeolocError as exc:
                return Availability(False, f"{exc.message}: {exc.hint}")
        from geoloc.models.loretta.config import XFEAT_BACKBONES

        xfeat = weights_path("xfeat")
        if backbone in XFEAT_BACKBONES and (xfeat is None or not xfeat.is_file()):
            return Availability(False, f"this checkpoint runs on XFeat features: {EXTRA_HINT}")
        if cfg.steer_turns and backbone in STEERERS and not STEERERS[backbone].is_file():
            return Availability(False, f"steerer not found at {STEERERS[backbone]}; set steer_turns = false")
        return Availability(True)

    def __init__(self, config=None, device: str = "cpu"):
        super().__init__(config, device)
        from geoloc.models.loretta.checkpoint import load_checkpoint

        self.device = resolve_device(device)
        self.model = load_checkpoint(self.config.weights_path, self.device, self.config.backbone_weights)
        held = self.model.config.backbone
        if self.config.backbone is not None and held != self.config.backbone:
            raise ConfigError(f"checkpoint {self.config.weights_path} holds a {held} model, not {self.config.backbone}")
        self.model.config = dataclasses.replace(
            self.model.config, consensus_hypotheses=self.config.consensus_hypotheses
        )
        self.model.consensus_seed = self.config.seed
        self.kept = _KeptDescriptors(self.config.kept_queries)
        self.steerer = None
        if self.config.steer_turns and self.model.config.quarter_turns and held in STEERERS:
            from geoloc.models.loretta.steerer import load_steerer

            self.steerer = load_steerer(STEERERS[held]).to(self.device)
        if self.config.runtime in ("onnx", "openvino") and self.device != "cpu":
            raise ConfigError(
                f"runtime = {self.config.runtime!r} runs on the CPU, not {self.device}", hint='use runtime = "torch"'
            )
        runtime = self._runtime()
        self.bfloat16 = self.config.precision == "bfloat16"
        if runtime == "onnx":
            from geoloc.models.loretta.onnx_runtime import OrtBackbone

            self.model.backbone = OrtBackbone(self.model.backbone, self.config.threads)
        elif runtime == "openvino":
            from geoloc.models.loretta.openvino_runtime import OvBackbone

            self.model.backbone = OvBackbone(self.model.backbone, self.config.threads, bfloat16=self.bfloat16)

    def _runtime(self) -> str:
        """The runtime the backbone runs on: ``runtime``, with ``auto`` resolved (see the config)."""
        if self.config.runtime != "auto":
            return self.config.runtime
        if self.device != "cpu":
            return "torch"
        from geoloc.models.loretta.onnx_runtime import onnxruntime_installed
        from geoloc.models.loretta.openvino_runtime import openvino_installed

        if openvino_installed():
            return "openvino"
        if self.config.precision == "bfloat16":
            return "torch"  # ONNX Runtime would run it in float32
        return "onnx" if onnxruntime_installed() else "torch"

    @property
    def rotation_period_deg(self) -> float:
        if self.known is not None:
            return 0.0  # the caller's hint is the angle: no view of the query to search
        return 90.0 if self.model.config.quarter_turns else 360.0  # it searches quarter turns itself

    def at_known_pose(self, rotation_deg: float = 0.0, reference_over_query: float | None = None) -> "LorettaAligner":
        """This aligner (the same model and settings) for a pair whose orientation is known: the reference turned
        counter-clockwise by ``rotation_deg`` about its centre shows the query's ground the way the query does.
        The model's sensed image is the reference so turned (same size: the corners that leave it are cut off)
        and the localization runs at that one orientation instead of the quarter-turn search; its outputs are
        mapped back to the reference. ``reference_over_query``: the ground the reference spans over the ground
        the query spans (per side), when known: the localization then runs at the one search scale nearest it
        (both images go to ``input_size``, so that ratio is the reference's ground sampling over the query's and
        a search scale f divides it by f), else at each search scale in turn, until the search's stop. The fine
        stage runs its first level twice. A model without ``quarter_turns`` has nothing to search and runs as
        always, on the turned reference."""
        known = copy.copy(self)
        scales = None
        if reference_over_query is not None and reference_over_query > 0:
            every = self.model.config.search_scales
            scales = (min(every, key=lambda f: abs(math.log(f) - math.log(reference_over_query))),)
        known.known = (float(rotation_deg) % 360.0, scales)
        return known

    def _align(self, query, reference, query_mask, reference_mask) -> Correspondences:
        import torch

        t0 = time.perf_counter()
        (hq, wq), (hr, wr) = query.shape[:2], reference.shape[:2]
        size = self.config.input_size
        q = _to_tensor(query, size).to(self.device)
        r = _to_tensor(reference, size).to(self.device)
        t1 = time.perf_counter()
        previous = torch.get_num_threads()
        if self.config.threads:
            torch.set_num_threads(self.config.threads)
        registration = self.config.registration
        search = {"search_factor": self.config.search_factor}
        # the fine stage may fall back on the search's next hypotheses (none at a known pose: one is searched)
        alternatives = self.config.fine_candidates - 1 if registration == "fine" and self.known is None else 0
        turned, back = r, None  # the model's sensed image, and its normalized coordinates → the reference's
        if self.known is not None:
            from geoloc.models.loretta.quarter_turns import rotate_image, rotation_matrix

            if self.known[0]:
                turned, back = rotate_image(r, self.known[0]), rotation_matrix(-self.known[0], r.shape[-2:])
            if self.model.config.quarter_turns:
                search = {"turns": (0,), "scales": self.known[1], "search_factor": 1.0}
        try:
            with torch.inference_mode():
                out = self.model.predict(
                    q,
                    turned,
                    localization_only=registration == "fine",
                    search_turns=self.config.search_turns,
                    bfloat16=self.bfloat16,
                    settle_confidence=self.config.settle_confidence,
                    more_below=self.config.search_more_below,
                    steerer=self.steerer,
                    ref_features=self.kept.get(query),
                    alternatives=alternatives,
                    **search,
                )
            if back is not None:
                out["affine"] = back.to(out["affine"]) @ out["affine"]
                if "warp" in out:
                    out["warp"] = out["warp"] @ back.T.to(out["warp"])
            if registration == "fine":
                warp_n, match = _localized(out, size)
            else:
                warp_n = out["warp"][0].float().cpu().numpy()  # (h, w, 2) normalized reference coords
                match = out["matchability"][0].float().cpu().numpy()  # (h, w)
            t2 = time.perf_counter()
            fine_ok, candidate = None, 0
            if registration != "learned":
                from geoloc.models.loretta.fine import LEVELS

                # at a known pose the one localization has no other hypothesis to lose to, and its affine can be
                # a token (16 model px) off, the edge of the first level's ±16 px capture: that level runs twice
                levels = LEVELS[:1] + LEVELS if self.known is not None else LEVELS
                refine = _fine_stage(q, r, query_mask, reference_mask, levels)
                warp_n, match, fine_ok = refine(warp_n, match)
                # where the fine stage finds no consistent patches, the kept hypothesis is likely wrong: the next
                # most confident ones (fine_candidates) are refined in turn, and the first that it refines is kept
                for i, alternative in enumerate(out.pop("alternatives", []), 1):
                    if fine_ok:
                        break
                    tried = refine(*_localized(alternative, size))
                    if tried[2]:
                        out.update(alternative)
                        (warp_n, match, fine_ok), candidate = tried, i
            A = out["affine"][0].double().cpu().numpy()
        finally:
            torch.set_num_threads(previous)
        t3 = time.perf_counter()
        kq, kr, conf = self._sample(warp_n, match, (wq, hq), (wr, hr), query_mask, reference_mask)
        dense_warp, dense_match = self._dense(warp_n, match, (wq, hq), (wr, hr), query_mask)
        t4 = time.perf_counter()
        timing = {
            "prepare": t1 - t0,
            "model": t2 - t1,
            "fine": t3 - t2,
            "sample": t4 - t3,
            "affine_status": int(out["affine_status"][0]),
        }
        if fine_ok is not None:
            timing["fine_ok"], timing["fine_candidate"] = fine_ok, candidate
        if "quarter_turns" in out:
            timing["quarter_turns"] = int(out["quarter_turns"][0])
            timing["localizations"] = out["localizations"]
        from geoloc.models.loretta.quarter_turns import confidence

        return Correspondences(
            kq,
            kr,
            conf,
            (wq, hq),
            (wr, hr),
            warp=dense_warp,
            matchability=dense_match,
            affine_prior=affine_to_pixels(A, (wq, hq), (wr, hr)),
            timing=timing,
            pair_confidence=float(confidence(out)[0]),
        )

    def _sample(self, warp_n, match, qsize, rsize, qmask, rmask):
        """Draw up to ``num_samples`` model-grid pixels without replacement → points in each image's frame.

        Weighted sampling by the Efraimidis–Spirakis keys u^(1/w): the first ``num_samples`` valid pixels in key
        order are a weighted sample of the valid ones, so the masks are looked up only for pixels in that order.
        """
        h, w = match.shape
        m = match.reshape(-1)
        if self.config.sampling == "matchability":
            weights = np.where(m >= self.config.min_matchability, m, 0.0)
        else:
            weights = np.ones_like(m)
        idx = np.flatnonzero(weights > 0)
        rng = np.random.default_rng(self.config.seed)
        cost = np.log(rng.random(idx.size)) / -weights[idx]  # ascending cost = descending key
        n, chunk = self.config.num_samples, 2 * self.config.num_samples
        picked_q, picked_r, picked_c = [], [], []
        order = None
        for start in range(0, idx.size, chunk):
            if start == 0 and idx.size > chunk:  # usually enough: only the best `chunk` need ordering
                best = np.argpartition(cost, chunk - 1)[:chunk]
                cand = idx[best[np.argsort(cost[best])]]
            else:
                if order is None:
                    order = idx[np.argsort(cost)]
                cand = order[start : start + chunk]
            q_norm = np.stack([(2 * (cand % w) + 1) / w - 1, (2 * (cand // w) + 1) / h - 1], axis=-1)
            kq = _norm_to_px(q_norm, *qsize)
            kr = _norm_to_px(warp_n.reshape(-1, 2)[cand].astype(np.float64), *rsize)
            ok = np.isfinite(kr).all(axis=1) & _lookup(qmask, kq) & _lookup(rmask, kr)
            picked_q.append(kq[ok])
            picked_r.append(kr[ok])
            picked_c.append(m[cand[ok]])
            if sum(len(c) for c in picked_c) >= n:
                break
        if not picked_c:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        return np.concatenate(picked_q)[:n], np.concatenate(picked_r)[:n], np.concatenate(picked_c)[:n]

    @staticmethod
    def _dense(warp_n, match, qsize, rsize, qmask):
        """Model-grid outputs → warp (Hq, Wq, 2) in reference pixels (NaN off the query mask) and matchability."""
        import cv2

        wq, hq = qsize
        if (warp_n.shape[1], warp_n.shape[0]) != (wq, hq):  # half-pixel-centre resampling, as align_corners=False
            warp_n = cv2.resize(warp_n, (wq, hq), interpolation=cv2.INTER_LINEAR)
            match = cv2.resize(match, (wq, hq), interpolation=cv2.INTER_LINEAR)
        warp = _norm_to_px(warp_n, *rsize).astype(np.float32)
        warp[~qmask] = np.nan
        match = np.where(qmask, np.clip(match, 0, 1), 0).astype(np.float32)
        return warp, match
