"""Catalog import, object metadata, symmetries, train/test split, user meshes, prompts."""
import json

import numpy as np
import pytest
import trimesh

from oryon.data.assets import import_catalogs, import_user_mesh
from oryon.data.catalog import (CATALOG_DIR, AssetConfig, config_fingerprint, load_catalog_parts, miniature_entries,
                                parse_properties, tabletop_entries)
from oryon.data.descriptions import colour_name, describe, dominant_colours
from oryon.data.symmetry import find_symmetries
from oryon.data.taxonomy import object_category, split_objects
from oryon.data.bop import BopDataset, read_models_info
from oryon.data.prompts import PROMPT_VARIANTS, prompt_variant, substitute_synonym
from oryon.model.templates import apply_templates, clip_templates
from oryon.errors import OryonInputError
from conftest import requires_catalogs

FEW = ["KatorLegaz#28", "KatorLegaz#34", "Scopia#118"]  # coffee mug (handle), round plate, medicine box


def test_properties_parsing():
    text = "# comment\nname#1=Bill 10\\u20ac\nwidth#1 = 12.5\n\n! other comment\ncreator#1=A & B"
    p = parse_properties(text)
    assert p == {"name#1": "Bill 10\u20ac", "width#1": "12.5", "creator#1": "A & B"}


def test_colour_words():
    assert colour_name([250, 250, 250]) == "white"
    assert colour_name([10, 10, 10]) == "black"
    assert colour_name([128, 128, 128]) == "grey"
    assert colour_name([220, 30, 30]) == "red"
    assert colour_name([30, 60, 200]) == "blue"
    assert colour_name([40, 180, 40]) == "green"
    assert colour_name([110, 70, 30]) == "brown"
    cols = np.array([[250, 250, 250]] * 70 + [[30, 60, 200]] * 25 + [[220, 30, 30]] * 5)
    assert dominant_colours(cols) == ["white", "blue"]
    desc, wrong = describe("Teapot", np.array([80.0, 60.0, 50.0]), ["white", "blue"], patterned=True)
    assert desc == "small white and blue patterned teapot"
    assert wrong.endswith("teapot") and "white" not in wrong and "blue" not in wrong and "large" in wrong


def test_symmetry_detection():
    cyl = trimesh.creation.cylinder(radius=40, height=100, sections=128)
    sample = lambda m, s: trimesh.sample.sample_surface(m, 4000, seed=s)[0]  # noqa: E731
    sym = find_symmetries(sample(cyl, 0), sample(cyl, 1), 128.0)
    assert sym == {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    # a "mug": the handle breaks the rotational symmetry
    handle = trimesh.creation.box((20, 10, 60), transform=np.array(
        [[1, 0, 0, 50], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float))
    mug = trimesh.util.concatenate([cyl, handle])
    sym = find_symmetries(sample(mug, 0), sample(mug, 1), 140.0)
    assert "symmetries_continuous" not in sym
    box = trimesh.creation.box((100, 60, 30))
    syms = find_symmetries(sample(box, 0), sample(box, 1), 120.0)["symmetries_discrete"]
    assert len(syms) == 3  # 180 deg about x, y and z
    for s in syms:
        R = np.asarray(s).reshape(4, 4)[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.trace(R), -1)


@requires_catalogs
def test_tabletop_filter_and_catalog_scaling():
    entries = tabletop_entries()
    assert len(entries) > 100
    assert all(max(e.width, e.depth, e.height) <= 40 for e in entries)
    assert not any("plug" in e.name.lower() or "switch" in e.name.lower() for e in entries)
    mug = next(e for e in entries if e.source_id == "KatorLegaz#28")
    parts = load_catalog_parts(mug, CATALOG_DIR)
    lo = np.min([p.bounds[0] for p in parts], axis=0)
    hi = np.max([p.bounds[1] for p in parts], axis=0)
    # width -> x, depth -> y, height -> z (Z up), in mm, centred at the box centre
    assert np.allclose(hi - lo, [85.0, 120.0, 108.0], atol=0.01)
    assert np.allclose(hi + lo, 0, atol=1e-6)


@requires_catalogs
def test_import_writes_bop_models_and_is_cached(tmp_path):
    models = tmp_path / "models"
    objects = import_catalogs(models, only=FEW)
    assert sorted(objects) == [1, 2, 3]
    info = read_models_info(models / "models_info.json")
    names = {o: m["name"] for o, m in objects.items()}
    for oid, meta in objects.items():
        ply = models / f"obj_{oid:06d}.ply"
        assert ply.is_file() and ply.with_suffix(".glb").is_file()
        mesh = trimesh.load(ply, force="mesh", process=False)
        v = np.asarray(mesh.vertices)
        far = np.linalg.norm(v[:, None] - v[None, ::max(1, len(v) // 500)], axis=-1).max()
        assert info[oid]["diameter"] >= far - 1e-3  # PLY stores float32
        assert np.allclose(v.max(0) + v.min(0), 0, atol=1e-3)  # origin at the box centre
        assert mesh.visual.kind == "vertex"
        for key in ("name", "category", "description", "synonyms", "misleading", "licence", "creator",
                    "source_catalog", "source_model", "split"):
            assert key in meta
        assert meta["name"].lower() in meta["description"] and meta["name"].lower() in meta["misleading"]
        assert meta["description"] != meta["misleading"]
        assert "CC" in meta["licence"]
    by_name = {names[o]: o for o in objects}
    assert "symmetries_continuous" in info[by_name["Plate"]]
    assert "symmetries_continuous" not in info[by_name["Coffee mug"]]
    # textured model: its texture is kept in the GLB
    glb = trimesh.load(models / f"obj_{by_name['Medicine box']:06d}.glb", force="scene")
    assert any(getattr(g.visual, "kind", None) == "texture" for g in glb.geometry.values())
    # cached: a second import does not rewrite anything
    mtime = (models / "obj_000001.ply").stat().st_mtime_ns
    assert import_catalogs(models, only=FEW) == objects
    assert (models / "obj_000001.ply").stat().st_mtime_ns == mtime
    # BopDataset sees the metadata
    (tmp_path / "test").mkdir()
    ds = BopDataset(tmp_path, "test")
    assert ds.objects[1]["name"] == names[1]
    assert len(ds.model(1).vertices) > 0


def test_split_holds_out_objects_and_categories():
    cats = ["cup"] * 8 + ["kettle"] * 3 + ["shoe"] * 2 + ["toy"] * 5 + ["bowl"]
    objects = {i + 1: {"category": c, "source_model": f"m{i}"} for i, c in enumerate(cats)}
    cfg = AssetConfig(heldout_categories=("kettle", "shoe"), test_every=4)
    split = split_objects(objects, cfg)
    assert split == split_objects(objects, cfg)  # deterministic
    train = {objects[i]["category"] for i, s in split.items() if s == "train"}
    test = {objects[i]["category"] for i, s in split.items() if s == "test"}
    assert {"kettle", "shoe"} <= test and not ({"kettle", "shoe"} & train)
    assert sum(s == "test" for i, s in split.items() if objects[i]["category"] == "cup") == 2
    assert {"cup", "toy", "bowl"} <= train  # every other category keeps training objects


@requires_catalogs
def test_catalog_split_has_heldout_categories():
    entries = tabletop_entries()
    objects = {i: {"category": object_category(e.name), "source_model": e.model} for i, e in enumerate(entries)}
    split = split_objects(objects)
    test_cats = {objects[i]["category"] for i, s in split.items() if s == "test"}
    train_cats = {objects[i]["category"] for i, s in split.items() if s == "train"}
    assert set(AssetConfig().heldout_categories) <= test_cats - train_cats
    assert 0.15 < sum(s == "test" for s in split.values()) / len(split) < 0.4


@requires_catalogs
def test_miniatures_add_training_objects_and_leave_the_test_split_alone(tmp_path):
    # the tabletop import keeps the identity its datasets were made with
    assert config_fingerprint(AssetConfig(), None) == "1f43345fb112"
    assert config_fingerprint(AssetConfig(scope="all"), None) != config_fingerprint(AssetConfig(), None)
    cfg = AssetConfig(scope="all")
    minis = miniature_entries(cfg)
    assert len(minis) > 300 and not {e.source_id for e in minis} & {e.source_id for e in tabletop_entries(cfg)}
    assert all(100.0 - 1e-6 <= 10 * max(e.width, e.depth, e.height) <= 350.0 + 1e-6 for e in minis)
    sofa, yucca = "BlendSwap-CC-0#132", "BlendSwap-CC-BY#85"  # a sofa, and a plant (a held-out category)
    tabletop = import_catalogs(tmp_path / "tabletop", AssetConfig(), only=FEW)
    both = import_catalogs(tmp_path / "all", cfg, only=FEW + [sofa, yucca])
    assert {k: (v["name"], v["split"]) for k, v in both.items() if k in tabletop} == \
        {k: (v["name"], v["split"]) for k, v in tabletop.items()}
    extra = {k: v for k, v in both.items() if k not in tabletop}
    assert [(v["name"], v["category"], v["split"], v["miniature"]) for v in extra.values()] == \
        [("Sofa", "sofa", "train", True)]
    assert min(extra) > max(tabletop)
    size = max(read_models_info(tmp_path / "all" / "models_info.json")[min(extra)][k] for k in ("size_x", "size_y", "size_z"))
    assert 100.0 <= size <= 351.0


def test_import_user_mesh(tmp_path):
    box = trimesh.creation.box((0.1, 0.05, 0.02))  # metres
    box.visual.vertex_colors = np.tile([220, 30, 30, 255], (len(box.vertices), 1))
    path = tmp_path / "brick.ply"
    box.export(path)
    models = tmp_path / "models"
    oid = import_user_mesh(path, "brick", None, scale_to_mm=1000.0, models_dir=models)
    oid2 = import_user_mesh(path, "big brick", "a red brick", scale_to_mm=2000.0, models_dir=models, symmetric=True)
    assert (oid, oid2) == (1, 2)
    info = read_models_info(models / "models_info.json")
    assert np.isclose(info[1]["size_x"], 100) and np.isclose(info[2]["size_z"], 40)
    assert np.isclose(info[1]["diameter"], np.linalg.norm([100, 50, 20]))
    assert len(info[2]["symmetries_discrete"]) == 3
    objects = {int(k): v for k, v in json.loads((models / "objects.json").read_text()).items()}
    assert objects[1]["description"] == "small red brick"  # diameter 114 mm < 120
    assert objects[2]["description"] == "a red brick" and objects[2]["split"] == "test"
    with pytest.raises(OryonInputError):
        import_user_mesh(tmp_path / "missing.obj", "x", models_dir=models)
    with pytest.raises(OryonInputError):
        import_user_mesh(path, "x", scale_to_mm=0, models_dir=models)


def test_prompts():
    t = clip_templates()
    assert len(t) == 80 and all("{}" in x for x in t)
    assert apply_templates("red mug")[0] == t[0].format("red mug")
    meta = {"name": "Coffee mug", "description": "white coffee mug", "misleading": "large red coffee mug",
            "synonyms": ["cup"]}
    assert [prompt_variant(meta, v) for v in PROMPT_VARIANTS] == \
        ["white coffee mug", "coffee mug", "large red coffee mug", "object"]
    rng = np.random.default_rng(0)
    assert substitute_synonym("white coffee mug", meta, rng, p=1.0) == "white cup"
    assert substitute_synonym("white coffee mug", meta, rng, p=0.0) == "white coffee mug"
    with pytest.raises(OryonInputError):
        prompt_variant(meta, "nonsense")


def test_user_mesh_keeps_vertex_colours(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    colours = np.where(mesh.vertices[:, 2:3] > 0, [250, 250, 250, 255], [20, 40, 200, 255]).astype(np.uint8)
    mesh.visual.vertex_colors = colours
    mesh.export(tmp_path / "ball.ply")
    oid = import_user_mesh(tmp_path / "ball.ply", "ball", models_dir=tmp_path / "models")
    back = trimesh.load(tmp_path / "models" / f"obj_{oid:06d}.ply", force="mesh", process=False)
    assert set(map(tuple, np.unique(back.visual.vertex_colors[:, :3], axis=0))) == {(250, 250, 250), (20, 40, 200)}
    meta = json.loads((tmp_path / "models" / "objects.json").read_text())[str(oid)]
    assert meta["colours"] == ["white", "blue"] or meta["colours"] == ["blue", "white"]
