"""`oryon paper-table`: the paper's Tables 1 (REAL275) and 2 (Toyota-Light) in one command.

Per dataset it runs the four experiments of the paper that need no third-party segmenter or matcher,
all with PointDSC, on the authors' pairs (`oryon import-pairs`):
SIFT (the authors' variant, `sift.mode=paper`) and Oryon, each with oracle masks and with Oryon's
predicted masks ("Ours" in the paper), and writes one markdown file with the paper's numbers beside ours.
The OVSeg and ObjectMatch rows of the paper are not reproduced (neither method is part of Oryon).
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

from oryon.config import apply_overrides
from oryon.errors import OryonInputError
from oryon.evaluation.runner import EvalConfig, evaluate
from oryon.evaluation.tables import METRIC_COLUMNS, results_table

DATASET_TITLES = {"real275": "REAL275 (paper Table 1)", "tyol": "Toyota-Light (paper Table 2)"}
# (method, prior) -> AR, VSD, MSSD, MSPD, ADD, mIoU as printed in the paper (rows 1, 3, 7, 9)
PAPER_RESULTS = {
    "real275": {("sift", "oracle"): (34.1, 16.5, 37.9, 48.0, 16.4, 100.0),
                ("sift", "predicted"): (24.4, 12.2, 27.3, 33.8, 12.8, 66.5),
                ("oryon", "oracle"): (46.5, 32.1, 50.9, 56.7, 34.9, 100.0),
                ("oryon", "predicted"): (32.2, 23.6, 36.6, 36.4, 24.3, 66.5)},
    "tyol": {("sift", "oracle"): (30.3, 7.3, 39.6, 44.1, 14.1, 100.0),
             ("sift", "predicted"): (27.2, 5.7, 35.4, 40.6, 9.9, 68.1),
             ("oryon", "oracle"): (34.1, 13.9, 42.9, 45.5, 22.9, 100.0),
             ("oryon", "predicted"): (30.3, 12.1, 37.5, 41.4, 20.9, 68.1)},
}
EXPERIMENTS = (("sift", "oracle"), ("sift", "predicted"), ("oryon", "oracle"), ("oryon", "predicted"))
_LABELS = {"sift": "SIFT", "oryon": "Oryon", "oracle": "Oracle", "predicted": "Ours"}


def experiment_config(base: EvalConfig, method: str, prior: str) -> EvalConfig:
    """The paper's setting of one row: the network's (visual) matches, PointDSC alone (no depth
    verification, no ICP), the authors' SIFT, full prompts."""
    cfg = copy.deepcopy(base)
    cfg.method, cfg.prior, cfg.prompt = method, prior, "full"
    cfg.pipeline.matching.descriptor = "visual"
    reg = cfg.pipeline.registration
    reg.solver, reg.verify, reg.icp = "pointdsc", False, False
    cfg.sift.mode = "paper"
    return cfg


def _rows(dataset: str, summaries: dict) -> list[dict]:
    rows = []
    for method, prior in EXPERIMENTS:
        label, mask = _LABELS[method], _LABELS[prior]
        if (method, prior) in summaries:
            s = summaries[(method, prior)]
            rows.append({"method": f"{label} (this run, {s['n_pairs']} pairs)", "mask": mask,
                         **{k: s.get(k) for k in METRIC_COLUMNS}})
        rows.append({"method": f"{label} (paper)", "mask": mask,
                     **dict(zip(METRIC_COLUMNS, PAPER_RESULTS[dataset][(method, prior)]))})
    return rows


def paper_table(datasets: dict[str, str | Path], out: str | Path, base: EvalConfig | None = None,
                runs_dir: str | Path | None = None, pairs_files: dict[str, str | Path] | None = None,
                progress: bool = True) -> str:
    """Run the experiments on each of `datasets` ({"real275" | "tyol": BOP root}) and write `out` (.md).

    Runs go to `runs_dir/<dataset>/<method>-<prior>/` (default: beside `out`), resumable like
    `oryon evaluate`. Pairs: `pairs_files[dataset]`, else ROOT/pairs/test.json. Returns the markdown.
    """
    if not datasets:
        raise OryonInputError("give at least one dataset: --real275 DIR and/or --tyol DIR")
    unknown = set(datasets) - set(PAPER_RESULTS)
    if unknown:
        raise OryonInputError(f"unknown dataset(s) {sorted(unknown)}, choose from {sorted(PAPER_RESULTS)}")
    base = base or EvalConfig()
    out = Path(out)
    runs_dir = Path(runs_dir) if runs_dir else out.with_name(out.stem + "-runs")
    pairs_files = pairs_files or {}
    sections = ["# Oryon: the paper's pose tables, reproduced\n",
                f"Model `{base.pipeline.model}`, visual matches, solver PointDSC (no verification, no ICP), SIFT as the "
                "authors ran it (`sift.mode=paper`). "
                "\"Ours\" = Oryon's predicted masks. Recalls in %; \"(paper)\" rows are the published numbers.\n"]
    if base.pipeline.registration.pointdsc_random_weights and not base.pipeline.registration.pointdsc_weights:
        sections.append("**PointDSC ran with random weights: these numbers mean nothing.**\n")
    for dataset, root in datasets.items():
        summaries, seconds = {}, 0.0
        for method, prior in EXPERIMENTS:
            t0 = time.perf_counter()
            cfg = experiment_config(base, method, prior)
            summaries[(method, prior)] = evaluate(root, runs_dir / dataset / f"{method}-{prior}", cfg,
                                                  pairs_file=pairs_files.get(dataset), progress=progress)
            seconds += time.perf_counter() - t0
        n = summaries[EXPERIMENTS[0]]["n_pairs"]
        sections.append(f"## {DATASET_TITLES[dataset]}\n\n{n} pairs from `{root}`; {seconds:.0f} s for the four runs.\n\n"
                        + results_table(_rows(dataset, summaries)))
    text = "\n".join(sections)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text


def paper_table_config(model: str, overrides: list[str], limit: int | None, workers: int) -> EvalConfig:
    """The base evaluation config of `oryon paper-table` from its command-line options."""
    cfg = EvalConfig(limit=limit, workers=workers)
    cfg.pipeline.model, cfg.pipeline.registration.solver = model, "pointdsc"
    return apply_overrides(cfg, overrides)
