"""`oryon report`: one self-contained HTML page for one or several `oryon evaluate` runs.

The page works offline on its own: CSS and the sorting / filtering script are inline, images are
data URIs. It holds the summary table, each run's sensitivity plots, AR per object, AR per mask outcome
(when the pair JSONs carry `mask_outcome`, e.g. {"anchor": "hit", "query": "miss"}) and a gallery with
one row per pair: runs over the same pairs sit side by side in that row. The gallery starts worst
first (`worst_first` on the first run: failed, then the highest MSSD error) and sorts by any column.

Thumbnails are rendered from the dataset named in each run's config.json: the anchor and query with
their GT visible masks (the pair JSONs do not store predicted masks), and per run the object model
drawn in the query at the estimated pose (coloured by its 3D coordinates), the GT mask outlined.
"""
from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from oryon.data.bop import BopDataset, read_json
from oryon.errors import OryonInputError
from oryon.evaluation.tables import METRIC_COLUMNS
from oryon.geometry import rotation_error_deg

THUMB_WIDTH = 160
THUMB_JPEG_QUALITY = 80
MODEL_POINTS = 4000
PLOT_FILES = ("ar_vs_iou.png", "ar_vs_cam_distance.png")
MASK_OUTCOMES = ("hit", "partial", "miss", "empty")


@dataclass
class Run:
    """One evaluate run: its folder, label, config.json, summary.json and pair JSONs by pair id."""

    path: Path
    label: str
    config: dict
    summary: dict
    pairs: dict[int, dict] = field(default_factory=dict)


def load_run(run_dir: str | Path) -> Run:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise OryonInputError(f"no run folder {run_dir}")
    for name in ("config.json", "summary.json"):
        if not (run_dir / name).is_file():
            raise OryonInputError(f"{run_dir} is not an `oryon evaluate` output: {name} is missing")
    summary = read_json(run_dir / "summary.json")
    pairs = {}
    for path in sorted((run_dir / "pairs").glob("*.json")):
        record = read_json(path)
        if not isinstance(record, dict) or "pair_id" not in record:
            raise OryonInputError(f"{path} is not a pair result (no pair_id)")
        pairs[int(record["pair_id"])] = record
    if not pairs:
        raise OryonInputError(f"{run_dir / 'pairs'} holds no pair results")
    label = " / ".join(str(summary[k]) for k in ("method", "mask", "solver") if summary.get(k)) or run_dir.name
    return Run(run_dir, label, read_json(run_dir / "config.json"), summary, pairs)


def _unique_labels(runs: list[Run]) -> None:
    """Runs with the same method label are told apart by their folder name."""
    for run in runs:
        if sum(r.label == run.label for r in runs) > 1:
            run.label = f"{run.label} ({run.path.name})"


# ----------------------------------------------------------------------------- per-pair numbers


def ar_percent(record: dict) -> float:
    """The pair's AR in % (a failed pair scores 0)."""
    return 0.0 if record.get("failed") or record.get("AR") is None else 100.0 * float(record["AR"])


def mssd_error(record: dict) -> float:
    """MSSD error in mm; infinite for a failed pair (the worst possible error)."""
    value = record.get("e_mssd")
    return math.inf if record.get("failed") or value is None else float(value)


def rotation_error(record: dict) -> float:
    """Rotation error of T_pred against T_gt in degrees; infinite for a failed pair."""
    if record.get("failed") or record.get("T_pred") is None:
        return math.inf
    return rotation_error_deg(np.asarray(record["T_pred"])[:3, :3], np.asarray(record["T_gt"])[:3, :3])


def worst_first(records: list[dict]) -> list[dict]:
    """Pairs ordered worst first: highest MSSD error (failed first), then lowest AR, then pair id."""
    return sorted(records, key=lambda r: (-mssd_error(r), ar_percent(r), int(r["pair_id"])))


def _group_ar(records: list[dict], key) -> dict:
    """{group: (mean AR in %, count)} over the records, grouped by key(record) (None = skipped)."""
    groups: dict = {}
    for r in records:
        g = key(r)
        if g is not None:
            groups.setdefault(g, []).append(ar_percent(r))
    return {g: (float(np.mean(v)), len(v)) for g, v in groups.items()}


# ----------------------------------------------------------------------------- thumbnails


def _jpeg_uri(rgb: np.ndarray, width: int = THUMB_WIDTH) -> str:
    height = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
    small = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, THUMB_JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _png_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


class ThumbnailMaker:
    """Renders a run's pair thumbnails from its dataset (config.json: data root, split, pair list)."""

    def __init__(self, config: dict):
        from oryon.data.pairs import load_pairs

        self.ds = BopDataset(config["data"], config["split"])
        self.pairs = {p.pair_id: p for p in load_pairs(config["pairs_file"])}
        self._points: dict[int, np.ndarray] = {}

    def _model_points(self, obj_id: int) -> np.ndarray:
        import trimesh

        if obj_id not in self._points:
            mesh = self.ds.model(obj_id)
            self._points[obj_id] = np.asarray(trimesh.sample.sample_surface(mesh, MODEL_POINTS, seed=0)[0])
        return self._points[obj_id]

    def masks(self, pair_id: int) -> str | None:
        """Anchor and query side by side, GT visible masks tinted."""
        from oryon import visualization as viz

        p = self.pairs.get(pair_id)
        if p is None:
            return None
        a = viz.overlay_mask(self.ds.rgb(p.scene_a, p.im_a), self.ds.mask_visib(p.scene_a, p.im_a, p.gt_idx_a), viz.MASK_A_COLOR)
        q = viz.overlay_mask(self.ds.rgb(p.scene_q, p.im_q), self.ds.mask_visib(p.scene_q, p.im_q, p.gt_idx_q), viz.MASK_Q_COLOR)
        if a.shape != q.shape:
            q = cv2.resize(q, (a.shape[1], a.shape[0]), interpolation=cv2.INTER_AREA)
        return _jpeg_uri(np.concatenate([a, q], axis=1), 2 * THUMB_WIDTH)

    def pose(self, record: dict) -> str | None:
        """The query, GT mask outlined, with the model at the estimated pose (None: no estimate)."""
        from oryon import visualization as viz
        from oryon.metrics import query_pose_from_relative

        p = self.pairs.get(int(record["pair_id"]))
        if p is None or record.get("T_pred") is None:
            return None
        view = self.ds.view(p.scene_q, p.im_q)
        T_m2c_a = self.ds.gt(p.scene_a, p.im_a)[p.gt_idx_a]["T_m2c"]
        T_est = query_pose_from_relative(np.asarray(record["T_pred"]), T_m2c_a)
        image = viz.overlay_coordinates((0.6 * view.rgb).astype(np.uint8), self._model_points(p.obj_id), T_est,
                                        view.K, alpha=0.85)
        gt_q = self.ds.mask_visib(p.scene_q, p.im_q, p.gt_idx_q)
        cv2.drawContours(image, cv2.findContours(gt_q.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)[0],
                         -1, viz.MASK_Q_COLOR, 2)
        return _jpeg_uri(image)


# ----------------------------------------------------------------------------- HTML


def _e(x) -> str:
    return html.escape(str(x))


def _num(value: float | None, digits: int = 1) -> str:
    if value is None or math.isnan(value):
        return "-"
    return "\u221e" if math.isinf(value) else f"{value:.{digits}f}"


def _sort_value(value: float) -> str:
    """A number for the page's sorter; infinities as +-1e300 (JSON has no infinity)."""
    return "1e300" if value == math.inf else ("-1e300" if value == -math.inf else repr(float(value)))


def _summary_table(runs: list[Run]) -> str:
    head = "".join(f"<th>{c}</th>" for c in ("Run", "Method", "Segm. prior", "Solver", *METRIC_COLUMNS,
                                             "pairs", "failed", "s / pair"))
    rows = []
    for run in runs:
        s = run.summary
        cells = [run.path.name, s.get("method", "-"), s.get("mask", "-"), s.get("solver", "-")]
        cells += [_num(s.get(k)) for k in METRIC_COLUMNS]
        cells += [s.get("n_pairs", len(run.pairs)), s.get("n_failed", "-"), _num(s.get("seconds_per_pair"), 2)]
        rows.append("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in cells) + "</tr>")
    return f'<table class="data" id="summary"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'


def _group_table(table_id: str, first_header: str, groups: list[tuple[str, str]], runs: list[Run], key) -> str:
    """Rows = groups (value, label); columns = runs; cells 'AR (n)'."""
    per_run = [_group_ar(list(run.pairs.values()), key) for run in runs]
    head = f"<th>{_e(first_header)}</th>" + "".join(f"<th>{_e(r.label)}</th>" for r in runs)
    rows = []
    for value, label in groups:
        cells = []
        for stats in per_run:
            ar, n = stats.get(value, (None, 0))
            cells.append(f"<td>{_num(ar)} <small>({n})</small></td>" if n else "<td>-</td>")
        rows.append(f"<tr><td>{_e(label)}</td>{''.join(cells)}</tr>")
    return (f'<table class="data" id="{table_id}"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table>')


def _mask_outcome(record: dict, view: str):
    outcome = record.get("mask_outcome")
    if isinstance(outcome, dict):
        value = outcome.get(view)
        return str(value) if value is not None else None
    return None


def _mask_outcome_section(runs: list[Run]) -> str:
    records = [r for run in runs for r in run.pairs.values()]
    if not any(isinstance(r.get("mask_outcome"), dict) for r in records):
        return "<p>The pair results carry no <code>mask_outcome</code> field (runs made before mask diagnosis).</p>"
    parts = []
    for view in ("anchor", "query"):
        seen = {_mask_outcome(r, view) for r in records} - {None}
        values = [v for v in MASK_OUTCOMES if v in seen] + sorted(seen - set(MASK_OUTCOMES))
        parts.append(f"<h3>{view} mask</h3>" + _group_table(
            f"ar-per-outcome-{view}", "outcome", [(v, v) for v in values], runs,
            lambda r, view=view: _mask_outcome(r, view)))
    return "".join(parts)


def _gallery(runs: list[Run], names: dict[int, str], makers: list[ThumbnailMaker | None]) -> str:
    pair_ids = sorted({pid for run in runs for pid in run.pairs})
    first = runs[0]
    order = worst_first([first.pairs[p] for p in pair_ids if p in first.pairs])
    ordered = [int(r["pair_id"]) for r in order] + [p for p in pair_ids if p not in first.pairs]
    cols = [("ar", "AR %", 1), ("mssd", "MSSD err. mm", -1), ("mspd", "MSPD err. px", -1), ("rot", "rot. err. deg", -1)]
    head1 = '<th rowspan="2" data-key="pair" data-dir="1">pair</th><th rowspan="2" data-key="obj" data-dir="1">object</th>' \
            '<th rowspan="2">GT masks (anchor | query)</th>'
    head1 += "".join(f'<th colspan="{len(cols) + 2}" class="run run-{i}">{_e(r.label)}</th>' for i, r in enumerate(runs))
    head2 = ""
    for i in range(len(runs)):
        head2 += f'<th class="run run-{i}">pose</th>'
        head2 += "".join(f'<th class="run run-{i} sortable" data-key="{k}-{i}" data-dir="{d}" '
                         f'title="sort (click again to reverse)">{t}</th>' for k, t, d in cols)
        head2 += f'<th class="run run-{i}">failure / masks</th>'
    body = []
    for pid in ordered:
        any_rec = next(run.pairs[pid] for run in runs if pid in run.pairs)
        obj_id = int(any_rec["obj_id"])
        maker = next((m for run, m in zip(runs, makers) if m is not None and pid in run.pairs), None)
        thumb = maker.masks(pid) if maker is not None else None
        attrs = {"pair": str(pid), "obj": str(obj_id)}
        cells = [f"<td>{pid}</td>",
                 f'<td>{_e(names.get(obj_id, f"object {obj_id}"))}<br><small>"{_e(any_rec.get("prompt", ""))}"</small></td>',
                 "<td>" + (f'<img src="{thumb}" alt="masks">' if thumb else "-") + "</td>"]
        for i, (run, m) in enumerate(zip(runs, makers)):
            rec = run.pairs.get(pid)
            if rec is None:
                cells.append(f'<td class="run run-{i}" colspan="{len(cols) + 2}">not in this run</td>')
                for k, _, d in cols:
                    attrs[f"{k}-{i}"] = "1e300" if d == 1 else "-1e300"
                continue
            values = {"ar": ar_percent(rec), "mssd": mssd_error(rec),
                      "mspd": math.inf if rec.get("failed") or rec.get("e_mspd") is None else float(rec["e_mspd"]),
                      "rot": rotation_error(rec)}
            for k, v in values.items():
                attrs[f"{k}-{i}"] = _sort_value(v)
            attrs[f"failed-{i}"] = "1" if rec.get("failed") else "0"
            pose = m.pose(rec) if m is not None else None
            cells.append(f'<td class="run run-{i}">' + (f'<img src="{pose}" alt="pose">' if pose else "no pose") + "</td>")
            cells += [f'<td class="run run-{i} num">{_num(values[k], 1)}</td>' for k, _, _ in cols]
            outcome = rec.get("mask_outcome")
            outcome_text = ", ".join(f"{k}: {v}" for k, v in outcome.items()) if isinstance(outcome, dict) else ""
            ious = [rec.get(f"iou_{v}") for v in ("anchor", "query")]
            iou = f"mask IoU A {ious[0]:.2f} / Q {ious[1]:.2f}" if all(isinstance(v, (int, float)) for v in ious) else ""
            cells.append(f'<td class="run run-{i} reason">{_e(rec.get("reason") or "")}'
                         f'<br><small>{_e(outcome_text)} {_e(iou)}</small></td>')
        data = " ".join(f'data-{k}="{_e(v)}"' for k, v in attrs.items())
        body.append(f"<tr {data}>{''.join(cells)}</tr>")
    return (f'<table class="data" id="gallery"><thead><tr>{head1}</tr><tr>{head2}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table>')


def _controls(runs: list[Run], names: dict[int, str]) -> str:
    objs = "".join(f'<option value="{o}">{_e(n)}</option>' for o, n in sorted(names.items(), key=lambda kv: kv[1]))
    methods = "".join(f'<label><input type="checkbox" class="run-toggle" value="{i}" checked> {_e(r.label)}</label>'
                      for i, r in enumerate(runs))
    sort_runs = "".join(f'<option value="{i}">{_e(r.label)}</option>' for i, r in enumerate(runs))
    return f"""<div id="controls">
<label>object <select id="filter-object"><option value="">all</option>{objs}</select></label>
<label>error <select id="filter-error"><option value="">all pairs</option><option value="failed">failed only</option>
<option value="ar0">AR = 0</option><option value="ar50">AR &lt; 50 %</option><option value="ok">AR &ge; 50 %</option></select></label>
<label>of run <select id="filter-run">{sort_runs}</select></label>
<span class="methods">methods: {methods}</span>
<span id="shown"></span></div>"""


_CSS = """body{font:13px/1.4 system-ui,sans-serif;margin:16px;color:#1b1b1b}h1{font-size:20px}h2{font-size:16px;margin-top:24px}
table.data{border-collapse:collapse;margin:6px 0}table.data td,table.data th{border:1px solid #ccd;padding:3px 6px;vertical-align:top}
table.data th{background:#eef1f6}th.sortable{cursor:pointer;text-decoration:underline dotted}th.sorted-1::after{content:" \\25B2"}
th.sorted--1::after{content:" \\25BC"}td.num{text-align:right;font-family:ui-monospace,monospace}td.reason{max-width:220px}
#gallery img{display:block;max-width:400px}.plots{display:flex;flex-wrap:wrap;gap:8px}.plots figure{margin:0}.plots img{width:310px}#controls{margin:8px 0;display:flex;gap:14px;flex-wrap:wrap}
.hidden-run{display:none}small{color:#555}"""

_JS = r"""
(function(){
const table=document.getElementById('gallery'), body=table.tBodies[0];
let sortKey='', sortDir=1;
function num(row,key){const v=row.getAttribute('data-'+key);return v===null?NaN:parseFloat(v);}
function sortBy(key,dir){
  const run=key.split('-')[1]||'0', rows=Array.from(body.rows);
  rows.sort((a,b)=>{const d=(num(a,key)-num(b,key))*dir; if(d) return d;
    const t=num(a,'ar-'+run)-num(b,'ar-'+run); if(t) return t; return num(a,'pair')-num(b,'pair');});
  rows.forEach(r=>body.appendChild(r)); sortKey=key; sortDir=dir; mark();
}
function mark(){table.querySelectorAll('th').forEach(th=>{th.classList.remove('sorted-1','sorted--1');
  if(th.dataset.key===sortKey) th.classList.add('sorted-'+sortDir);});}
table.querySelectorAll('th[data-key]').forEach(th=>{th.classList.add('sortable');th.addEventListener('click',()=>{
  const key=th.dataset.key;
  if(key===sortKey){Array.from(body.rows).reverse().forEach(r=>body.appendChild(r));sortDir=-sortDir;mark();}  // exact reversal
  else sortBy(key,parseInt(th.dataset.dir));});});
function filter(){
  const obj=document.getElementById('filter-object').value, err=document.getElementById('filter-error').value,
        run=document.getElementById('filter-run').value; let n=0;
  for(const r of body.rows){let ok=!obj||r.dataset.obj===obj; const ar=num(r,'ar-'+run), failed=r.getAttribute('data-failed-'+run)==='1';
    if(err==='failed') ok=ok&&failed; else if(err==='ar0') ok=ok&&ar===0; else if(err==='ar50') ok=ok&&ar<50; else if(err==='ok') ok=ok&&ar>=50&&ar<=100;
    r.hidden=!ok; if(ok) n++;}
  document.getElementById('shown').textContent=n+' of '+body.rows.length+' pairs shown';
}
['filter-object','filter-error','filter-run'].forEach(id=>document.getElementById(id).addEventListener('change',filter));
document.querySelectorAll('.run-toggle').forEach(cb=>cb.addEventListener('change',()=>{
  document.querySelectorAll('.run-'+cb.value).forEach(el=>el.classList.toggle('hidden-run',!cb.checked));}));
filter();
})();
"""


def build_report(run_dirs: list[str | Path], thumbnails: bool = True) -> str:
    """The report page's HTML text (see the module docstring)."""
    if not run_dirs:
        raise OryonInputError("give at least one run folder of `oryon evaluate`")
    runs = [load_run(d) for d in run_dirs]
    _unique_labels(runs)
    makers: list[ThumbnailMaker | None] = []
    names: dict[int, str] = {}
    for run in runs:
        maker = None
        if thumbnails:
            try:
                maker = ThumbnailMaker(run.config)
            except (OryonInputError, KeyError) as e:
                raise OryonInputError(f"{run.path}: cannot open its dataset for thumbnails ({e}); "
                                      "use --no-thumbnails") from None
            for obj_id in {int(r["obj_id"]) for r in run.pairs.values()}:
                names.setdefault(obj_id, maker.ds.object_name(obj_id))
        makers.append(maker)
    for run in runs:
        for r in run.pairs.values():
            names.setdefault(int(r["obj_id"]), f"object {int(r['obj_id'])}")
    plots = "<div class='plots'>" + "".join(
        f'<figure><img src="{_png_uri(run.path / f)}" alt="{f}"><figcaption>{_e(run.label)}</figcaption></figure>'
        for run in runs for f in PLOT_FILES if (run.path / f).is_file()) + "</div>"
    objects = _group_table("ar-per-object", "object", sorted(((o, n) for o, n in names.items()), key=lambda kv: kv[1]),
                           runs, lambda r: int(r["obj_id"]))
    datasets = sorted({f"{run.config.get('data', '?')} ({run.config.get('split', '?')})" for run in runs})
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Oryon evaluation report</title>
<style>{_CSS}</style></head><body>
<h1>Oryon evaluation report</h1>
<p>{len(runs)} run(s) on {_e(', '.join(datasets))}. Recalls in %, AR = mean of VSD, MSSD and MSPD; a failed
pair scores 0. Thumbnails: GT visible masks; per run the object model at the estimated pose in the query
(GT query mask outlined).</p>
<h2>Summary</h2>{_summary_table(runs)}
<h2>Sensitivity</h2>{plots}
<h2>AR per object</h2>{objects}
<h2>AR per mask outcome</h2>{_mask_outcome_section(runs)}
<h2>Pairs (worst first)</h2>
<p>Click a column to sort (again to reverse); errors sort worst first. Failed pairs have an infinite error.</p>
{_controls(runs, names)}
{_gallery(runs, names, makers)}
<script>{_JS}</script></body></html>
"""


def write_report(run_dirs: list[str | Path], out: str | Path, thumbnails: bool = True) -> Path:
    from oryon.io import write_bytes_atomic

    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise OryonInputError(f"the report is an HTML file: give --out NAME.html, got {out}")
    return write_bytes_atomic(out, build_report(run_dirs, thumbnails).encode("utf-8"))
