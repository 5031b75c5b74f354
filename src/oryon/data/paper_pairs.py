"""The Oryon authors' test pairs and prompts (`oryon_data.zip`) -> our pair lists (`oryon import-pairs`).

`oryon_data.zip` holds, per dataset (`datasets/nocs/` for REAL275, `datasets/toyl/` for Toyota-Light):
- `fixed_split/<split>/instance_list.txt`, one pair per line (split `cross_scene_test` for REAL275):
      REAL275:      "<split>, <scene_a> <im_a>, <scene_q> <im_q>, <class_id> <model name>"
      Toyota-Light: "<split>, <scene_a> <im_a>, <scene_q> <im_q>, <obj_id>"
- the object names: `obj_names.json` (REAL275, keyed by model name) or `models_name.json` (Toyota-Light,
  keyed by object id), each a list [name, description, misleading description, ...];
  the authors' prompt is "<description> <name>" (`get_item_prompt`, add_description="yes").
The zip also has `annots.pkl` files (relative poses, correspondences): not read, since every pose
comes from the dataset's own ground truth here, so no pickle from the zip is ever loaded.
The dataset must be BOP: Toyota-Light as downloaded, REAL275 after `oryon convert-real275`.
"""
from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

from oryon.data.bop import BopDataset
from oryon.data.pairs import Pair, save_pairs
from oryon.errors import OryonInputError
from oryon.geometry import relative_pose
from oryon.io import write_json_atomic

DATASETS = {"real275": ("nocs", "obj_names.json"), "tyol": ("toyl", "models_name.json")}


class OryonData:
    """Text files of `oryon_data.zip`, read from the zip itself or from its unzipped folder."""

    def __init__(self, source: str | Path):
        self.source = Path(source)
        if zipfile.is_zipfile(self.source):
            with zipfile.ZipFile(self.source) as z:
                self.names = [n for n in z.namelist() if not n.endswith("/")]
        elif self.source.is_dir():
            self.names = [p.relative_to(self.source).as_posix() for p in self.source.rglob("*") if p.is_file()]
        else:
            raise OryonInputError(f"{source} is neither oryon_data.zip nor its unzipped folder")

    def read_text(self, name: str) -> str:
        if self.source.is_dir():
            return (self.source / name).read_text()
        with zipfile.ZipFile(self.source) as z:
            return z.read(name).decode()

    def find(self, pattern: str) -> list[str]:
        """Member names matching a regular expression (searched anywhere in the path)."""
        return sorted(n for n in self.names if re.search(pattern, n))


def _member(data: OryonData, folder: str, filename: str) -> str:
    hits = data.find(rf"(^|/){folder}/{re.escape(filename)}$") or data.find(rf"(^|/){re.escape(filename)}$")
    if not hits:
        raise OryonInputError(f"no {folder}/{filename} in {data.source}")
    return hits[0]


def split_list(data: OryonData, folder: str, split: str | None) -> tuple[str, str]:
    """(split name, member name of its instance_list.txt); the only split when none is named."""
    lists = data.find(rf"(^|/){folder}/fixed_split/[^/]+/instance_list\.txt$") or \
        data.find(r"(^|/)fixed_split/[^/]+/instance_list\.txt$")
    splits = {n.split("/")[-2]: n for n in lists}
    if not splits:
        raise OryonInputError(f"no {folder}/fixed_split/<split>/instance_list.txt in {data.source}")
    if split is None:
        if len(splits) > 1:
            raise OryonInputError(f"{data.source} has several splits ({', '.join(sorted(splits))}): pick one with --split")
        split = next(iter(splits))
    if split not in splits:
        raise OryonInputError(f"no split {split!r} in {data.source}; it has {', '.join(sorted(splits))}")
    return split, splits[split]


def parse_instance_line(line: str, dataset: str) -> tuple[int, int, int, int, str]:
    """(scene_a, im_a, scene_q, im_q, object key) of one instance_list.txt line; the key is the model
    name (REAL275) or the object id as text (Toyota-Light)."""
    parts = [p.strip() for p in line.split(",")]
    try:
        if len(parts) != 4:
            raise ValueError
        scene_a, im_a = (int(x) for x in parts[1].split())
        scene_q, im_q = (int(x) for x in parts[2].split())
        obj = parts[3].split()
        key = obj[1] if dataset == "real275" else str(int(obj[0]))
        if dataset == "real275":
            int(obj[0])
    except (ValueError, IndexError):
        raise OryonInputError(f"unexpected pair line {line.strip()!r} ({dataset} layout: "
                              "'split, scene im, scene im, object')") from None
    return scene_a, im_a, scene_q, im_q, key


def _names(data: OryonData, folder: str, filename: str) -> dict[str, list[str]]:
    member = _member(data, folder, filename)
    try:
        raw = json.loads(data.read_text(member))
        names = {str(k): [str(x) for x in v] for k, v in raw.items()}
    except (ValueError, TypeError, AttributeError):
        raise OryonInputError(f"{member} is not a JSON object of name lists") from None
    if any(len(v) < 2 for v in names.values()):
        raise OryonInputError(f"{member}: every object needs at least [name, description]")
    return names


def _obj_ids_by_key(ds: BopDataset, dataset: str) -> dict[str, int]:
    if dataset == "tyol":
        return {str(i): i for i in ds.models_info}
    found = {str(meta.get("model_name", meta.get("name"))): int(i) for i, meta in ds.objects.items()}
    if not found:
        raise OryonInputError(f"{ds.root} has no models/objects.json with REAL275 model names: "
                              "convert it with `oryon convert-real275` first")
    return found


def import_pairs(oryon_data: str | Path, dataset: str, root: str | Path, split: str | None = None,
                 out: str | Path | None = None, bop_split: str = "test") -> dict:
    """Write the authors' pairs of `dataset` ("real275" | "tyol") for the BOP dataset at `root`.

    Writes `out` (default ROOT/pairs/test.json) and adds name, prompt ("description name") and misleading
    prompt of every object to ROOT/models/objects.json (for the prompt ablation). Returns a summary.
    """
    if dataset not in DATASETS:
        raise OryonInputError(f"unknown dataset {dataset!r}, choose one of {tuple(DATASETS)}")
    folder, names_file = DATASETS[dataset]
    data = OryonData(oryon_data)
    split, list_member = split_list(data, folder, split)
    names = _names(data, folder, names_file)
    ds = BopDataset(root, bop_split)
    obj_ids = _obj_ids_by_key(ds, dataset)

    pairs: list[Pair] = []
    for line in data.read_text(list_member).splitlines():
        if not line.strip():
            continue
        scene_a, im_a, scene_q, im_q, key = parse_instance_line(line, dataset)
        if key not in obj_ids:
            raise OryonInputError(f"pair {line.strip()!r}: object {key!r} is not in {ds.models_dir}")
        if key not in names:
            raise OryonInputError(f"pair {line.strip()!r}: object {key!r} has no entry in {names_file}")
        obj_id = obj_ids[key]
        ends = []
        for scene, im in ((scene_a, im_a), (scene_q, im_q)):
            try:
                anns = ds.gt(scene, im)
            except (KeyError, OryonInputError):
                raise OryonInputError(f"pair {line.strip()!r}: no image {im} in scene {scene} of {ds.root / bop_split}") from None
            idx = [i for i, a in enumerate(anns) if a["obj_id"] == obj_id]
            if not idx:
                raise OryonInputError(f"pair {line.strip()!r}: object {obj_id} is not annotated in scene {scene} image {im}")
            ends.append((idx[0], anns[idx[0]]["T_m2c"]))
        (gt_a, T_a), (gt_q, T_q) = ends
        name, description = names[key][0], names[key][1]
        pairs.append(Pair(len(pairs), obj_id, scene_a, im_a, gt_a, scene_q, im_q, gt_q,
                          f"{description} {name}", relative_pose(T_a, T_q)))
    if not pairs:
        raise OryonInputError(f"{list_member} lists no pairs")

    objects_path = ds.root / "models" / "objects.json"
    objects = {str(k): v for k, v in ds.objects.items()}
    for key, obj_id in obj_ids.items():
        if key in names:
            entry = names[key]
            objects[str(obj_id)] = {**objects.get(str(obj_id), {}), "name": entry[0],
                                    "description": f"{entry[1]} {entry[0]}",
                                    **({"misleading": f"{entry[2]} {entry[0]}"} if len(entry) > 2 else {})}
    objects_path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(objects_path, objects)
    out = Path(out) if out else ds.root / "pairs" / "test.json"
    save_pairs(out, pairs)
    return {"dataset": dataset, "split": split, "pairs": len(pairs), "objects": len({p.obj_id for p in pairs}),
            "out": str(out)}
