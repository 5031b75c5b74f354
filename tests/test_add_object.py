"""`oryon add-object`: OBJ textures found as the MTL names them, a warning without texture,
implausible sizes and duplicate names refused unless asked for."""
import json
import logging

import numpy as np
import pytest
import trimesh
from PIL import Image

from oryon.cli import main
from oryon.data.bop import read_models_info

GREEN = (20, 200, 40)
_OBJ = """mtllib {mtl}
v -25 -25 0
v 25 -25 0
v 0 25 0
v 0 0 50
vt 0 0
vt 1 0
vt 0 1
vt 1 1
usemtl skin
f 1/1 2/2 3/3
f 1/1 2/2 4/4
f 1/1 3/3 4/4
f 2/2 3/3 4/4
"""


def asset_pack(root, mtl_rel="mug.mtl", texture_rel="../../textures/green.png"):
    """An asset-pack layout: root/models/mug/mug.obj, its MTL at `mtl_rel` (from the OBJ) naming the
    texture at `texture_rel` (from the MTL), the image in root/textures/. Sizes in mm (50 mm)."""
    obj_dir = root / "models" / "mug"
    obj_dir.mkdir(parents=True)
    (root / "textures").mkdir()
    Image.fromarray(np.full((8, 8, 3), GREEN, np.uint8)).save(root / "textures" / "green.png")
    mtl = obj_dir / mtl_rel
    mtl.parent.mkdir(parents=True, exist_ok=True)
    mtl.write_text(f"newmtl skin\nKd 1 1 1\nmap_Kd {texture_rel}\n")
    (obj_dir / "mug.obj").write_text(_OBJ.format(mtl=mtl_rel))
    return obj_dir / "mug.obj"


def add(mesh, models, *extra):
    return main(["add-object", str(mesh), "--models", str(models), "--name", "Mug", *extra])


def baked_colours(models, oid=1):
    ply = trimesh.load(models / f"obj_{oid:06d}.ply", force="mesh", process=False)
    return np.unique(ply.visual.vertex_colors[:, :3], axis=0)


@pytest.mark.parametrize("mtl_rel, texture_rel", [
    ("mug.mtl", "../../textures/green.png"),              # texture outside the mesh folder
    ("../../materials/mug.mtl", "../textures/green.png"),  # MTL elsewhere too: relative to the MTL
    ("mug.mtl", "..\\..\\textures\\green.png"),          # Windows separators
])
def test_textures_resolved_relative_to_the_mtl(tmp_path, mtl_rel, texture_rel, caplog):
    mesh = asset_pack(tmp_path / "pack", mtl_rel, texture_rel)
    with caplog.at_level(logging.WARNING, logger="oryon"):
        assert add(mesh, tmp_path / "models") == 0
    assert [tuple(c) for c in baked_colours(tmp_path / "models")] == [GREEN]
    glb = trimesh.load(tmp_path / "models" / "obj_000001.glb", force="scene")
    assert all(g.visual.material.baseColorTexture is not None for g in glb.geometry.values())
    assert not caplog.records


def test_missing_texture_and_untextured_mesh_warn(tmp_path, caplog):
    mesh = asset_pack(tmp_path / "pack", texture_rel="nowhere/green.png")
    (tmp_path / "pack" / "textures" / "green.png").unlink()
    with caplog.at_level(logging.WARNING, logger="oryon"):
        assert add(mesh, tmp_path / "models") == 0
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "not found" in text and "nowhere/green.png" in text and "no texture image" in text


def test_implausible_size_refused_with_the_likely_unit(tmp_path, capsys):
    box = trimesh.creation.box((0.09, 0.05, 0.03))  # metres: 0.09 mm at the default scale
    box.export(tmp_path / "box.ply")
    models = tmp_path / "models"
    assert main(["add-object", str(tmp_path / "box.ply"), "--models", str(models), "--name", "Box"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "0.09 mm across" in err and "--scale-to-mm 1000 (90 mm)" in err and "--force" in err
    assert not models.exists() or not (models / "objects.json").exists()
    assert main(["add-object", str(tmp_path / "box.ply"), "--models", str(models), "--name", "Box", "--force"]) == 0
    assert np.isclose(read_models_info(models / "models_info.json")[1]["size_x"], 0.09)
    assert main(["add-object", str(tmp_path / "box.ply"), "--models", str(models), "--name", "Box 2",
                 "--scale-to-mm", "1000"]) == 0


def test_duplicate_name_refused_unless_replace(tmp_path, capsys):
    mesh = asset_pack(tmp_path / "pack")
    models = tmp_path / "models"
    assert add(mesh, models) == 0
    assert main(["add-object", str(mesh), "--models", str(models), "--name", " mug "]) == 2
    assert "already has an object named" in capsys.readouterr().err
    assert add(mesh, models, "--replace", "--description", "green mug") == 0
    objects = json.loads((models / "objects.json").read_text())
    assert list(objects) == ["1"] and objects["1"]["description"] == "green mug"
