"""`oryon evaluate`: run a method over a split's pair list and score it with the BOP metrics.

Per pair, ``OUT/pairs/<pair_id>.json`` holds the estimate, the GT, every recall and the time of each
stage; ``OUT/summary.json`` and ``OUT/table.md`` (laid out like the paper's Table 1) summarise them,
with the sensitivity plots beside. Pairs already written are skipped, so an interrupted run resumes.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from oryon import parallel
from oryon.baselines.fpfh import FpfhBaselineConfig
from oryon.baselines.sift import SiftConfig
from oryon.config import PipelineConfig
from oryon.data.bop import BopDataset, scene_dir
from oryon.errors import OryonInputError, warn
from oryon.io import check_output_dir, files_digest, read_json, write_json_atomic
from oryon.settings import setting, validate_settings

METHODS = ("oryon", "sift", "xfeat", "fpfh", "gt-corr")
PRIORS = ("predicted", "oracle")
PROMPTS = ("full", "name", "misleading", "object")
SOLVER_LABELS = {"spectral": "Spectral", "ransac": "RANSAC", "pointdsc": "PointDSC"}


@dataclass
class EvalConfig:
    """What to evaluate. `prior` is the mask that restricts matching (GT visible masks for `oracle`,
    Oryon's predicted masks for `predicted`); gt-corr always uses oracle masks. The model, the solver and
    every other pipeline setting live in `pipeline` (one home: `--model` and `--solver` set them).
    `sift` configures the SIFT baseline (`--set sift.mode=paper` for the authors' variant)."""

    method: str = setting("oryon", choices=METHODS)
    prior: str = setting("predicted", choices=PRIORS)
    prompt: str = setting("full", choices=PROMPTS)
    limit: int | None = setting(None, ge=1)
    workers: int = setting(2, ge=1)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    fpfh: FpfhBaselineConfig = field(default_factory=FpfhBaselineConfig)
    sift: SiftConfig = field(default_factory=SiftConfig)

    def __post_init__(self) -> None:
        validate_settings(self)

    def validate(self) -> "EvalConfig":
        validate_settings(self)
        self.pipeline.registration.__post_init__()
        reg = self.pipeline.registration
        if reg.solver == "pointdsc":  # load (and check) the weights now, not in every worker
            from oryon.registration.pointdsc import get_pointdsc

            get_pointdsc(reg.pointdsc_weights, reg.pointdsc_random_weights, reg.seed)
        return self

    @property
    def uses_network(self) -> bool:
        """Whether the network runs: Oryon itself, or any method on predicted masks."""
        return self.method == "oryon" or self.prior == "predicted" and self.method != "gt-corr"

    def table_row(self) -> dict:
        """This experiment's labels for `results_table` (method, mask prior, solver)."""
        names = {"oryon": "Oryon", "sift": "SIFT", "xfeat": "XFeat+LighterGlue", "fpfh": "FPFH", "gt-corr": "GT corr."}
        method, pc = names[self.method], self.pipeline
        if self.method == "oryon":
            parts = [pc.matching.descriptor] + ["verify"] * pc.registration.verify + ["ICP"] * pc.registration.icp
            method += f" ({', '.join(parts)})"
        if self.method == "sift" and self.sift.mode == "paper":
            method += " (paper)"
        if self.prompt != "full":
            method += f" (prompt: {self.prompt})"
        mask = "Oracle" if self.method == "gt-corr" or self.prior == "oracle" else "Predicted"
        solver = "RANSAC + ICP (Open3D)" if self.method == "fpfh" else SOLVER_LABELS[pc.registration.solver]
        return {"method": method, "mask": mask, "solver": solver}


def other_visible_masks(ds: BopDataset, scene_id: int, im_id: int, gt_idx: int) -> list[np.ndarray]:
    """GT visible masks of an image's annotated objects other than annotation `gt_idx` (the target),
    for the mask diagnosis (`oryon.metrics.mask_outcome`)."""
    return [ds.mask_visib(scene_id, im_id, i) for i in range(len(ds.gt(scene_id, im_id))) if i != gt_idx]


class _Worker:
    """Per-process state: dataset, models and matchers are built once and reused for every pair."""

    def __init__(self, data_root: str, split: str, cfg: EvalConfig):
        from oryon.metrics import MetricsConfig

        self.ds = BopDataset(data_root, split)
        self.cfg = cfg
        self.metrics_cfg = MetricsConfig()
        self.objects: dict = {}
        self.pipe = None
        if cfg.uses_network:
            from oryon.pipeline import OryonPipeline

            self.pipe = OryonPipeline.from_pretrained(cfg.pipeline.model, cfg=cfg.pipeline)
        self.matcher = None
        if cfg.method not in ("oryon", "fpfh"):
            from oryon.baselines import make_matcher

            self.matcher = make_matcher("gt" if cfg.method == "gt-corr" else cfg.method,
                                        cfg.sift if cfg.method == "sift" else None)

    def eval_object(self, obj_id: int):
        from oryon.metrics import EvalObject

        if obj_id not in self.objects:
            if obj_id not in self.ds.models_info:
                raise OryonInputError(f"object {obj_id} has no entry in {self.ds.models_dir / 'models_info.json'}")
            mesh = self.ds.model(obj_id)
            self.objects[obj_id] = EvalObject.from_model_info(np.asarray(mesh.vertices), self.ds.models_info[obj_id],
                                                              mesh=mesh)
        return self.objects[obj_id]

    def __call__(self, pair) -> dict:
        from oryon.data.pairs import gt_correspondences
        from oryon.data.prompts import pair_prompt
        from oryon.metrics import camera_distance, mask_outcome, pair_ious, pair_mask_outcomes, score_relative_pose
        from oryon.pipeline import PoseResult, solve_pose

        cfg, ds = self.cfg, self.ds
        t_start = time.perf_counter()
        view_a, view_q = ds.view(pair.scene_a, pair.im_a), ds.view(pair.scene_q, pair.im_q)
        gt_a = ds.mask_visib(pair.scene_a, pair.im_a, pair.gt_idx_a)
        gt_q = ds.mask_visib(pair.scene_q, pair.im_q, pair.gt_idx_q)
        prompt = pair_prompt(pair.prompt, ds.objects.get(pair.obj_id, {}), cfg.prompt)
        timings = {"load": time.perf_counter() - t_start}

        if cfg.method == "oryon":
            result = self.pipe(view_a, view_q, prompt, masks=(gt_a, gt_q) if cfg.prior == "oracle" else None)
        else:
            t0 = time.perf_counter()
            if cfg.method == "gt-corr" or cfg.prior == "oracle":
                mask_a, mask_q = gt_a, gt_q
            else:
                mask_a, mask_q = self.pipe.predict_masks(view_a, view_q, prompt)
            timings["network"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            if cfg.method == "fpfh":
                from oryon.baselines.fpfh import fpfh_registration

                matches, reg = fpfh_registration(view_a.depth, view_a.K, mask_a, view_q.depth, view_q.K, mask_q,
                                                 cfg.fpfh)
                result = PoseResult(reg.T, mask_a, mask_q, matches, reg.inliers, reg.confidence, reg.reason,
                                    {"registration": time.perf_counter() - t0})
            else:
                gt_uv = gt_correspondences(ds, pair) if self.matcher.needs_gt else None
                matches = self.matcher(view_a.rgb, view_q.rgb, mask_a, mask_q, gt_uv=gt_uv)
                timings["matching"] = time.perf_counter() - t0
                result = solve_pose(matches, view_a, view_q, mask_a, mask_q, cfg.pipeline, {})
        timings.update(result.timings)

        t0 = time.perf_counter()
        T_gt_a = ds.gt(pair.scene_a, pair.im_a)[pair.gt_idx_a]["T_m2c"]
        T_gt_q = ds.gt(pair.scene_q, pair.im_q)[pair.gt_idx_q]["T_m2c"]
        scores = score_relative_pose(result.T_aq, T_gt_a, T_gt_q, self.eval_object(pair.obj_id), view_q.K,
                                     view_q.depth, self.metrics_cfg)
        timings["metrics"] = time.perf_counter() - t0
        ious = pair_ious(result.mask_a, gt_a, result.mask_q, gt_q)
        outcomes = pair_mask_outcomes(
            mask_outcome(result.mask_a, gt_a, other_visible_masks(ds, pair.scene_a, pair.im_a, pair.gt_idx_a)),
            mask_outcome(result.mask_q, gt_q, other_visible_masks(ds, pair.scene_q, pair.im_q, pair.gt_idx_q)))
        return {
            "pair_id": pair.pair_id, "obj_id": int(pair.obj_id), "prompt": prompt,
            "T_pred": None if result.T_aq is None else result.T_aq.tolist(),
            "T_gt": np.asarray(pair.T_aq).tolist(),
            **{k: v for k, v in scores.items()},
            **ious, **outcomes,
            "cam_distance_mm": camera_distance(T_gt_a, T_gt_q),
            "n_matches": int(len(result.matches)), "n_inliers": int(np.sum(result.inliers)),
            "confidence": float(result.confidence), "reason": result.reason,
            "timings": {k: round(v, 4) for k, v in timings.items()},
        }


_WORKER: _Worker | None = None


def _init_worker(data_root: str, split: str, cfg: EvalConfig, threads: int) -> None:
    global _WORKER
    import torch

    torch.set_num_threads(threads)
    parallel.WORKERS = max(1, min(parallel.WORKERS, threads))  # the processes already share the cores
    _WORKER = _Worker(data_root, split, cfg)


def _run_pair(args) -> str:
    pair, out_path = args
    write_json_atomic(out_path, _WORKER(pair))
    return out_path


def _pair_file(out: Path, pair) -> Path:
    return out / "pairs" / f"{pair.pair_id:06d}.json"


def _dataset_digest(ds: BopDataset, pairs_file: Path) -> str:
    """Fingerprint of what the pairs are scored on: the models' info and the GT and cameras of every
    scene the pair list uses (cheap: JSON files only)."""
    from oryon.data.pairs import load_pairs

    scenes = sorted({s for p in load_pairs(pairs_file) for s in (p.scene_a, p.scene_q)})
    files = [ds.models_dir / "models_info.json"]
    for sid in scenes:
        folder = scene_dir(ds.root, ds.split, sid)
        files += [folder / "scene_gt.json", folder / "scene_camera.json"]
    return files_digest(files)


def _reusable(path: Path, pair) -> bool:
    """True when a per-pair result from an earlier run is complete; a damaged one is removed (with a
    warning) so that it is computed again."""
    if not path.is_file():
        return False
    try:
        record = read_json(path)
        ok = isinstance(record, dict) and record.get("pair_id") == pair.pair_id and isinstance(record.get("timings"), dict)
    except OryonInputError:
        ok = False
    if not ok:
        warn(f"{path} is damaged: computing this pair again")
        path.unlink()
    return ok


def _fuller_summary(out: Path, n_pairs: int) -> int | None:
    """The pair count of an existing summary.json covering more pairs than this run, else None."""
    try:
        n_old = read_json(out / "summary.json").get("n_pairs", 0) if (out / "summary.json").is_file() else 0
    except (OryonInputError, AttributeError):
        return None
    return int(n_old) if isinstance(n_old, int) and n_old > n_pairs else None


def evaluate(data_root: str | Path, out_dir: str | Path, cfg: EvalConfig | None = None, split: str = "test",
             pairs_file: str | Path | None = None, progress: bool = True) -> dict:
    """Evaluate `cfg.method` on the pairs of `split` and write per-pair JSONs, summary, table and plots."""
    from oryon.data.pairs import load_pairs
    from oryon.evaluation.plots import sensitivity_plots
    from oryon.evaluation.tables import results_table
    from oryon.metrics import mask_outcome_table, summarize, summarize_mask_outcomes

    cfg = (cfg or EvalConfig()).validate()
    data_root, out = Path(data_root), Path(out_dir)
    pairs_file = Path(pairs_file) if pairs_file else data_root / "pairs" / f"{split}.json"
    if not pairs_file.is_file():
        raise OryonInputError(f"no pair list {pairs_file}: make one with `oryon synth` or oryon.data.pairs.save_pairs")
    pairs = load_pairs(pairs_file)[: cfg.limit]
    ds = BopDataset(data_root, split)  # fail early on a wrong dataset path
    check_output_dir(out)
    weights = None
    if cfg.uses_network:
        from oryon.pipeline import check_model_files, trained_weight_files

        check_model_files(cfg.pipeline)
        # the weights' content, not only their name: "lite" names whichever checkpoint is shipped
        weights = files_digest(trained_weight_files(cfg.pipeline))
    (out / "pairs").mkdir(parents=True, exist_ok=True)
    run_id = {"config": {k: v for k, v in asdict(cfg).items() if k not in ("limit", "workers")},
              "weights_sha256": weights,
              # where the dataset and pair list are (`oryon report` reads them) and what they hold
              "data": str(data_root.resolve()), "split": split, "pairs_file": str(pairs_file.resolve()),
              "pairs_sha256": files_digest([pairs_file]), "data_sha256": _dataset_digest(ds, pairs_file)}
    if (out / "config.json").is_file():
        old = read_json(out / "config.json")
        if old != run_id:
            what = [k for k in run_id if not isinstance(old, dict) or old.get(k) != run_id[k]]
            raise OryonInputError(f"{out} holds results of another {', '.join(what)}: use another --out")
    write_json_atomic(out / "config.json", run_id)
    todo = [(p, str(_pair_file(out, p))) for p in pairs if not _reusable(_pair_file(out, p), p)]

    t0 = time.perf_counter()
    workers = max(1, min(cfg.workers, len(todo)))
    bar = tqdm(total=len(pairs), initial=len(pairs) - len(todo), desc=f"evaluate {cfg.method}", disable=not progress)
    threads = max(1, (os.cpu_count() or 1) // workers)
    if workers == 1:
        _init_worker(str(data_root), split, cfg, threads)
        for item in todo:
            _run_pair(item)
            bar.update()
    elif todo:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, _init_worker, (str(data_root), split, cfg, threads)) as pool:
            for _ in pool.imap_unordered(_run_pair, todo):
                bar.update()
    bar.close()
    elapsed = time.perf_counter() - t0

    per_pair = [read_json(_pair_file(out, p)) for p in pairs]
    summary = summarize(per_pair)
    stage_keys = sorted({k for r in per_pair for k in r["timings"]})
    summary["seconds_per_pair"] = float(np.mean([sum(r["timings"].values()) for r in per_pair]))
    summary["seconds_per_stage"] = {k: float(np.mean([r["timings"].get(k, 0.0) for r in per_pair])) for k in stage_keys}
    summary["wall_seconds_this_run"] = elapsed
    summary["mask_outcomes"] = summarize_mask_outcomes(per_pair)
    summary |= cfg.table_row()
    fuller = _fuller_summary(out, len(pairs))
    if fuller:  # a --limit run over a finished one: report, but keep the complete results on disk
        warn(f"kept {out / 'summary.json'} of {fuller} pairs; this run's {len(pairs)} pairs are not saved as summary")
        return summary
    write_json_atomic(out / "summary.json", summary)
    (out / "table.md").write_text(results_table([summary]) + "\n" + mask_outcome_table(summary["mask_outcomes"]))
    sensitivity_plots(per_pair, out)
    return summary
