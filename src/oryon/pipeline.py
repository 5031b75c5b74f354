"""`OryonPipeline`: text prompt + two RGB-D views -> masks, matches and the relative pose T_A->Q.

The one end-to-end object behind both the CLI (`oryon estimate`, `oryon demo`, `oryon evaluate`)
and the Python API::

    pipe = OryonPipeline.from_pretrained("lite")
    result = pipe(anchor_view, query_view, "red and white small mug")
    result.T_aq   # (4, 4), mm: object points in the anchor camera -> query camera
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from oryon.config import PipelineConfig, apply_overrides, profile_overrides
from oryon.data.images import resize_mask, write_mask
from oryon.data.prompts import check_prompt
from oryon.data.view import View, depth_unit_hint
from oryon.errors import OryonInputError
from oryon.geometry import backproject, cached_per_mask, masked_points, smooth_depth, subsample
from oryon.io import write_json_atomic
from oryon.mask_refine import refine_mask, refine_pair_hypotheses
from oryon.matching import Matches, lift_matches, match_features, match_points
from oryon.parallel import map_threads
from oryon.registration import (DepthEvidence, RegistrationConfig, RegistrationResult, for_spacing, register,
                                screening)
from oryon.registration.verify import StandardisedColours

EVIDENCE_POINTS = 2000  # object points per view used to verify a pose: plenty for shares, cheap to project


@dataclass
class PoseResult:
    """Output of the pipeline (and of every evaluated method).

    T_aq: (4, 4) float64, translation in mm, maps anchor-camera points of the object to the query
        camera; None when no pose could be estimated (see `reason`).
    mask_a, mask_q: (H, W) bool object masks in each image (predicted, or the prior that was given).
    matches: pixel correspondences used for registration; inliers: (M,) bool over them.
    confidence: 0..1 from the registration; timings: seconds per stage (with the pose check of predicted
        masks, matching and registration summed over every registration tried).
    """

    T_aq: np.ndarray | None
    mask_a: np.ndarray
    mask_q: np.ndarray
    matches: Matches
    inliers: np.ndarray
    confidence: float
    reason: str | None = None
    timings: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.T_aq is not None

    def to_json(self) -> dict:
        return {
            "T_aq": None if self.T_aq is None else self.T_aq.tolist(),
            "units": "mm; T_aq maps object points in the anchor camera frame to the query camera frame",
            "confidence": float(self.confidence),
            "n_matches": int(len(self.matches)),
            "n_inliers": int(np.sum(self.inliers)),
            "mask_pixels": {"anchor": int(self.mask_a.sum()), "query": int(self.mask_q.sum())},
            "reason": self.reason,
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }

    def summary(self) -> str:
        if not self.ok:
            return f"no pose: {self.reason}"
        t = self.T_aq[:3, 3]
        return (f"T_aq translation [{t[0]:.1f}, {t[1]:.1f}, {t[2]:.1f}] mm, {int(np.sum(self.inliers))}/"
                f"{len(self.matches)} inlier matches, confidence {self.confidence:.2f}, "
                f"{sum(self.timings.values()):.2f} s")


def solve_pose(matches: Matches, anchor: View, query: View, mask_a: np.ndarray, mask_q: np.ndarray,
               cfg: PipelineConfig, timings: dict | None = None,
               registration: RegistrationConfig | None = None, cache: dict | None = None) -> PoseResult:
    """Lift pixel matches to 3D with depth and register them (under `registration`, default
    cfg.registration): the path every method shares. cache: a dict shared by calls on the same two views
    (`oryon.geometry.cached_per_mask`): each view's masked cloud and evidence are made once per mask."""
    timings = {} if timings is None else timings
    t0 = time.perf_counter()
    P_a, P_q, keep = lift_matches(matches, anchor.depth, anchor.K, query.depth, query.K)
    lifted = matches.subset(keep)
    clouds, rc = {}, for_spacing(registration or cfg.registration, matches.spacing)
    if rc.icp or rc.verify:
        clouds = {"cloud_a": masked_points(anchor.depth, anchor.K, mask_a, 0, cache),
                  "cloud_q": masked_points(query.depth, query.K, mask_q, 1, cache)}
    if rc.verify:
        colours = rc.verify_colour_weight > 0

        def evidence(cloud: np.ndarray, view: View, mask: np.ndarray) -> DepthEvidence:
            return DepthEvidence(subsample(cloud, EVIDENCE_POINTS, rc.seed), view.depth, view.K, mask,
                                 StandardisedColours(view.rgb, mask) if colours else None)

        clouds["evidence"] = tuple(
            cached_per_mask(cache, ("evidence", side, rc.seed, colours), mask,
                            lambda: evidence(clouds[cloud], view, mask))
            for side, (cloud, view, mask) in enumerate((("cloud_a", anchor, mask_a), ("cloud_q", query, mask_q))))
    reg: RegistrationResult = register(P_a, P_q, rc, **clouds)
    timings["registration"] = time.perf_counter() - t0
    T, reason = reg.T, reg.reason
    if T is not None and reg.inliers.sum() < cfg.min_inliers:
        T, reason = None, f"too few inlier matches ({int(reg.inliers.sum())} < {cfg.min_inliers})"
    if reason and len(lifted) < len(matches):
        reason = f"{reason}; {len(matches) - len(lifted)} of {len(matches)} matches had no depth"
    if reason:  # the likeliest cause of a failure on good masks: depth in another unit
        hints = [f"{name}: {h}" for name, view, mask in (("anchor", anchor, mask_a), ("query", query, mask_q))
                 if (h := depth_unit_hint(np.where(mask, view.depth, 0.0)))]
        reason = "; ".join([reason, *hints])
    return PoseResult(T, mask_a, mask_q, lifted, reg.inliers, reg.confidence, reason, timings)


def trained_weight_files(cfg: PipelineConfig) -> list[Path]:
    """The files of trained fusion + decoder weights cfg names: cfg.model or cfg.checkpoint when
    they are files, else the shipped checkpoint a preset falls back to (when it is here)."""
    from oryon.model import list_presets
    from oryon.model.pretrained import PRETRAINED, pretrained_path

    if cfg.model not in list_presets():
        return [Path(cfg.model)] if Path(cfg.model).is_file() else []
    name = cfg.checkpoint or ("oryon-lite" if cfg.model == "lite" else None)
    if name in PRETRAINED:
        try:
            return [pretrained_path(name)]
        except OryonInputError:  # not shipped here: loading says so
            return []
    return [Path(name)] if name is not None and Path(name).is_file() else []


def check_model_files(cfg: PipelineConfig) -> None:
    """Fail fast, before any encoder is built or any output written, on an Oryon checkpoint file
    (cfg.model or cfg.checkpoint) that is damaged or not ours."""
    from oryon.model.factory import read_checkpoint

    for path in trained_weight_files(cfg):
        read_checkpoint(path)


def load_model(cfg: PipelineConfig):
    """The network named by cfg.model: a preset name or an Oryon checkpoint file."""
    from oryon.model import EncoderWeights, create_model, list_presets, load_checkpoint

    check_model_files(cfg)
    weights = EncoderWeights(clip=cfg.clip_weights, swin=cfg.swin_weights, catseg=cfg.catseg_weights)
    if cfg.model in list_presets():
        checkpoint = cfg.checkpoint or ("oryon-lite" if cfg.model == "lite" else None)
        if checkpoint is None:  # CAT-Seg weights only start training: they lack part of fusion and decoder
            raise OryonInputError(f"preset {cfg.model!r} has no trained fusion/decoder: --set checkpoint=FILE "
                                  "(from `oryon import-weights oryon_best.zip` or `oryon train`; "
                                  "catseg_weights alone leaves heads untrained)")
        return create_model(cfg.model, checkpoint, encoder_weights=weights)
    if not Path(cfg.model).is_file():
        raise OryonInputError(f"model {cfg.model!r} is neither a preset ({', '.join(list_presets())}) nor a file")
    return load_checkpoint(cfg.model, encoder_weights=weights)


class OryonPipeline:
    """Oryon end to end: encoders + fusion + decoder, mask-filtered NN matching, robust registration.

    Args:
        model: an `oryon.model.OryonModel` (trained fusion + decoder with its encoders).
        cfg: pipeline settings (matching, registration, mask threshold).
    """

    def __init__(self, model, cfg: PipelineConfig | None = None, device: str | torch.device | None = None):
        self.cfg = copy.deepcopy(cfg) if cfg is not None else PipelineConfig()
        if device is not None:
            self.cfg.device = str(device)
        self.device = torch.device(self.cfg.device)
        self.model = model.to(self.device).eval()
        self.model.set_encoder_dtype(self.cfg.encoder_dtype)
        self._grounding = None

    def class_grounding(self):
        """The `oryon.model.grounding.ClassGrounding` of cfg.mask_refinement (built at first use), on
        the lite text encoder's MiniLM, or a MiniLM of its own beside another text encoder."""
        c = self.cfg.mask_refinement
        if self._grounding is None:
            from oryon.model.encoders import MiniLMTextEncoder
            from oryon.model.grounding import ClassGrounding

            text = self.model.text_encoder
            text = text if isinstance(text, MiniLMTextEncoder) else MiniLMTextEncoder(num_templates=1)
            self._grounding = ClassGrounding(text.encode_sentences, c.class_crop_px, c.class_tau, str(self.device))
        self._grounding.configure(c.class_crop_px, c.class_tau)  # cfg may have changed since
        return self._grounding

    @classmethod
    def from_pretrained(cls, name_or_path: str = "lite", cfg: PipelineConfig | None = None,
                        overrides: list[str] | None = None,
                        device: str | torch.device | None = None, profile: str | None = None) -> "OryonPipeline":
        """Build from a preset ("lite": the shipped weights; "paper": CLIP + Swin, frozen weights from
        cfg.clip_weights / swin_weights / catseg_weights) or an Oryon .safetensors checkpoint path.

        cfg is copied, never changed; the overrides of `profile` (`oryon.config.PROFILES`: "fast",
        "paper"), then overrides ("section.key=value"), then device ("cpu", "cuda:0") apply to the copy.
        """
        cfg = copy.deepcopy(cfg) if cfg is not None else PipelineConfig()
        cfg.model = name_or_path
        cfg = apply_overrides(cfg, profile_overrides(profile) + list(overrides or []))
        if device is not None:
            cfg.device = str(device)
        return cls(load_model(cfg), cfg)

    def _tensor(self, rgb: np.ndarray) -> torch.Tensor:
        """(H, W, 3) uint8 -> (1, 3, H, W) float 0..1 (the encoders resize and normalise)."""
        return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float().div(255).to(self.device)

    @torch.no_grad()
    def _network(self, anchor: View, query: View, prompt: str) -> tuple[dict, float]:
        t0 = time.perf_counter()
        out = self.model(self._tensor(anchor.rgb), self._tensor(query.rgb), [prompt])
        net = {
            "feats_a": out["feats_a"][0].float().cpu().numpy(),
            "feats_q": out["feats_q"][0].float().cpu().numpy(),
            "prob_a": torch.sigmoid(out["mask_logits_a"][0, 0]).float().cpu().numpy(),
            "prob_q": torch.sigmoid(out["mask_logits_q"][0, 0]).float().cpu().numpy(),
        }
        return net, time.perf_counter() - t0

    def smoothed_views(self, *views: View) -> tuple[View, ...]:
        """The views with their depth smoothed as cfg.depth_smoothing_mm says (0: as they are)."""
        sigma = self.cfg.depth_smoothing_mm
        return views if sigma <= 0 else tuple(View(v.rgb, smooth_depth(v.depth, sigma), v.K) for v in views)

    def predict_masks(self, anchor: View, query: View, prompt: str) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (H, W) bool object masks in both images (the `predicted` prior for any method)."""
        probs = self.predict_probabilities(anchor, query, prompt)
        return self.pair_masks(*probs, *self.smoothed_views(anchor, query), prompt)

    def predict_probabilities(self, anchor: View, query: View, prompt: str) -> tuple[np.ndarray, np.ndarray]:
        """The network's object probabilities in 0..1, (h, w) float32 on its output grid, in both images."""
        net, _ = self._network(anchor, query, prompt)
        return net["prob_a"], net["prob_q"]

    def pair_masks(self, prob_a: np.ndarray, prob_q: np.ndarray, anchor: View, query: View,
                   prompt: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) bool object masks of both views from the network's (h, w) probabilities, as
        cfg.mask_refine says: each view on its own (none, depth) or both together (joint, which also
        reads the prompt's colour words)."""
        return self.pair_mask_hypotheses(prob_a, prob_q, anchor, query, prompt)[0][1:]

    def pair_mask_hypotheses(self, prob_a: np.ndarray, prob_q: np.ndarray, anchor: View, query: View,
                             prompt: str | None = None, top: int = 1,
                             counterparts: bool = False) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """Up to `top` (score, mask_a, mask_q) object hypotheses of both views, best first, then with
        `counterparts` those of `oryon.mask_refine._counterparts` (for the pose check): the jointly
        refined ones for cfg.mask_refine=joint, else the one pair of `image_mask` (score 1)."""
        if self.cfg.mask_refine == "joint":
            class_scores = None
            if prompt and self.cfg.mask_refinement.prompt_class_weight > 0:
                grounding, views = self.class_grounding(), (anchor, query)
                class_scores = lambda side, masks: grounding(views[side].rgb, masks, prompt)  # noqa: E731
            return refine_pair_hypotheses((prob_a, prob_q), (anchor, query), self.cfg.mask_threshold,
                                          self.cfg.mask_refinement, prompt, top, class_scores, counterparts)
        return [(1.0, *map_threads(self.image_mask, (prob_a, prob_q), (anchor, query)))]

    def image_mask(self, prob: np.ndarray, view: View) -> np.ndarray:
        """(H, W) bool object mask of one view from the network's (h, w) probabilities: thresholded at
        cfg.mask_threshold, then refined when cfg.mask_refine says so (joint refines like depth here:
        it needs both views, see `pair_masks`)."""
        if self.cfg.mask_refine in ("depth", "joint"):
            return refine_mask(prob, view, self.cfg.mask_threshold, self.cfg.mask_refinement)
        H, W = view.size
        return cv2.resize(prob, (W, H), interpolation=cv2.INTER_LINEAR) > self.cfg.mask_threshold

    def __call__(self, anchor: View, query: View, prompt: str,
                 masks: tuple[np.ndarray, np.ndarray] | None = None) -> PoseResult:
        """Estimate T_aq of the object named by `prompt`.

        masks: optional (H, W) bool masks for anchor and query used instead of the predicted ones
            (e.g. oracle masks in an evaluation). With given masks and geometric descriptors the network
            is not needed and does not run.
        """
        anchor, query = anchor.validate("anchor"), query.validate("query")
        prompt = check_prompt(prompt)
        timings: dict = {}
        if self.cfg.depth_smoothing_mm > 0:
            t0 = time.perf_counter()
            anchor, query = self.smoothed_views(anchor, query)
            timings["depth_smoothing"] = time.perf_counter() - t0
        descriptor = self.cfg.matching.descriptor
        net = None
        if masks is None or descriptor != "geometric":
            net, timings["network"] = self._network(anchor, query, prompt)
        cache: dict = {}  # the views' clouds, made once per mask (`oryon.geometry.cached_per_mask`)
        if masks is not None:
            return self._pose_from_masks(anchor, query, *(np.asarray(m, bool) for m in masks), net, timings,
                                         predicted=False, cache=cache)
        t0 = time.perf_counter()
        check = self.cfg.mask_refinement
        hypotheses = self.pair_mask_hypotheses(net["prob_a"], net["prob_q"], anchor, query, prompt,
                                               check.pose_check, counterparts=check.pose_check > 1)
        if self.cfg.mask_refine != "none":
            timings["mask_refine"] = time.perf_counter() - t0
        if len(hypotheses) == 1:
            return self._pose_from_masks(anchor, query, *hypotheses[0][1:], net, timings, cache=cache)
        # the object is the hypothesis pair whose masks also agree on a pose (see MaskRefineConfig.pose_check)
        trial = screening(self.cfg.registration) if check.pose_check_screen else self.cfg.registration
        results = []
        for _, mask_a, mask_q in hypotheses:
            results.append(self._pose_from_masks(anchor, query, mask_a, mask_q, net, dict(timings),
                                                 registration=trial, cache=cache))
            if results[-1].confidence >= check.pose_check_accept:  # agreed on a pose: the others are not tried
                break
        ranked = np.argsort([-score * max(r.confidence, 1e-3) ** check.pose_check_weight
                             for (score, _, _), r in zip(hypotheses, results)], kind="stable")
        chosen = results[ranked[0]]
        if trial != self.cfg.registration:  # the best pair registered in full; should that fail, the next best
            full = []
            for tried in (results[k] for k in ranked if len(results[k].matches)):
                full.append(solve_pose(tried.matches, anchor, query, tried.mask_a, tried.mask_q, self.cfg,
                                       dict(tried.timings, matching=0.0), cache=cache))
                if full[-1].ok:
                    break
            if full:  # the first success, else the best pair's failure
                chosen = full[-1] if full[-1].ok else full[0]
            results += full
        for stage in ("matching", "registration"):  # the cost of every hypothesis tried
            chosen.timings[stage] = sum(r.timings.get(stage, 0.0) for r in results)
        return chosen

    def _pose_from_masks(self, anchor: View, query: View, mask_a: np.ndarray, mask_q: np.ndarray,
                         net: dict | None, timings: dict, predicted: bool = True,
                         registration: RegistrationConfig | None = None, cache: dict | None = None) -> PoseResult:
        """Match inside the (H, W) bool masks (`predicted` by the network, or given) and register (under
        `registration`, default the pipeline's); `cache`: a `oryon.geometry.cached_per_mask` cache for
        these views."""
        descriptor = self.cfg.matching.descriptor
        if predicted and self.cfg.mask_refine == "none":  # the network's own cells, not a resized mask
            cell_a, cell_q = net["prob_a"] > self.cfg.mask_threshold, net["prob_q"] > self.cfg.mask_threshold
        else:  # a mask given or refined at image size restricts matching on the feature grid
            grid_a, grid_q = (net["prob_a"].shape, net["prob_q"].shape) if net else (mask_a.shape, mask_q.shape)
            cell_a, cell_q = resize_mask(mask_a, grid_a), resize_mask(mask_q, grid_q)
        for name, cells in (("anchor", cell_a), ("query", cell_q)):
            if cells.sum() < self.cfg.min_mask_pixels:
                return PoseResult(None, mask_a, mask_q, Matches.empty(), np.zeros(0, bool), 0.0,
                                  f"object not found in the {name} image ({int(cells.sum())} mask cells "
                                  f"< {self.cfg.min_mask_pixels}): check the prompt", timings)
        t0 = time.perf_counter()
        if descriptor == "visual":
            matches = match_features(net["feats_a"], net["feats_q"], cell_a, cell_q, anchor.size, query.size,
                                     self.cfg.matching)
        else:
            matches = self._match_shape(anchor, query, mask_a, mask_q, net, cache)
        timings["matching"] = time.perf_counter() - t0
        return solve_pose(matches, anchor, query, mask_a, mask_q, self.cfg, timings, registration, cache)

    def _match_shape(self, anchor: View, query: View, mask_a: np.ndarray, mask_q: np.ndarray,
                     net: dict | None, cache: dict | None = None) -> Matches:
        """Matches between the masked object clouds by geometric or fused point descriptors."""
        from oryon.descriptors import object_clouds, point_descriptors

        mc = self.cfg.matching
        cloud_a, cloud_q = object_clouds(anchor.depth, anchor.K, mask_a, query.depth, query.K, mask_q,
                                         mc.geometric, cache)
        desc = [point_descriptors(cloud, mc.descriptor, mc.geometric.visual_weight,
                                  None if net is None else net[feats], view.size)
                for cloud, view, feats in ((cloud_a, anchor, "feats_a"), (cloud_q, query, "feats_q"))]
        return match_points(desc[0], desc[1], cloud_a, cloud_q, mc)


OUTPUT_FILES = ("pose.json", "mask_anchor.png", "mask_query.png", "masks.png", "matches.png", "pose.png",
                "model_at_pose.png")


def write_outputs(out_dir: str | Path, anchor: View, query: View, prompt: str, result: PoseResult,
                  model_points: np.ndarray | None = None, T_m2c_anchor: np.ndarray | None = None,
                  T_gt: np.ndarray | None = None) -> Path:
    """Write pose.json, both masks and the pictures (masks, matches, pose) into out_dir, as one set
    (`oryon.io.write_file_set`: files of an earlier run are replaced, never mixed with these).

    model_points: optional (N, 3) surface points of the object model (mm) and T_m2c_anchor its (4, 4)
        pose in the anchor: the model, coloured by its 3D coordinates, is drawn in the query at
        T_aq @ T_m2c_anchor (as in the paper's figures).
    """
    from oryon import visualization as viz
    from oryon.io import write_file_set

    info = result.to_json() | {"prompt": prompt}
    if T_gt is not None:
        info["T_aq_gt"] = np.asarray(T_gt).tolist()

    def write(out: Path) -> None:
        write_mask(out / "mask_anchor.png", result.mask_a)
        write_mask(out / "mask_query.png", result.mask_q)
        viz.save_png(out / "masks.png", viz.side_by_side(
            [viz.overlay_mask(anchor.rgb, result.mask_a), viz.overlay_mask(query.rgb, result.mask_q)]))
        viz.save_png(out / "matches.png", viz.draw_matches(anchor.rgb, query.rgb, result.matches.uv_a,
                                                           result.matches.uv_q, result.inliers,
                                                           mask_a=result.mask_a, mask_q=result.mask_q))
        if result.ok:
            points_a = backproject(anchor.depth, anchor.K, result.mask_a)[0]
            viz.save_png(out / "pose.png", viz.pose_panel(
                anchor.rgb, query.rgb, result.mask_a, result.mask_q, result.matches.uv_a, result.matches.uv_q,
                result.inliers, points_a, result.T_aq, query.K, prompt, title_lines=[result.summary()],
                T_aq_gt=T_gt))
            if model_points is not None and T_m2c_anchor is not None:
                T_m2c_query = result.T_aq @ np.asarray(T_m2c_anchor)
                viz.save_png(out / "model_at_pose.png",
                             viz.overlay_coordinates(query.rgb, model_points, T_m2c_query, query.K))
        write_json_atomic(out / "pose.json", info)

    write_file_set(out_dir, OUTPUT_FILES, write, commit_name="pose.json")
    return Path(out_dir)
