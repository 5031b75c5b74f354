"""A tiny real dataset for the reliability tests: two user meshes, rendered at 160 x 120 (a few seconds)."""
from pathlib import Path

from oryon.cli import main

SYNTH_ARGS = ["--split", "train", "--pairs", "4", "--set", "width=160", "--set", "height=120",
              "--set", "views_per_scene=2", "--set", "objects_per_scene=[2,2]", "--set", "min_scenes=3",
              "--set", "pairs_per_scene=1", "--set", "min_matches_train=5", "--set", "min_px_visib=20",
              "--set", "texture_px=64"]


def make_models(folder: Path) -> Path:
    """A BOP models folder with a red box and a blue can (made in metres, imported in mm)."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    box = trimesh.creation.box((0.08, 0.05, 0.12))
    box.visual.vertex_colors = [200, 30, 30, 255]
    box.export(folder / "box.ply")
    can = trimesh.creation.cylinder(0.04, 0.1)
    can.visual.vertex_colors = [30, 30, 200, 255]
    can.export(folder / "can.ply")
    models = folder / "models"
    for mesh, name, text in (("box.ply", "Red box", "small red box"), ("can.ply", "Blue can", "blue can")):
        assert main(["add-object", str(folder / mesh), "--models", str(models), "--name", name, "--description",
                     text, "--scale-to-mm", "1000", "--split", "train"]) == 0
    return models


def make_dataset(folder: Path, models: Path) -> Path:
    data = folder / "data"
    assert main(["synth", str(data), "--models", str(models), *SYNTH_ARGS]) == 0
    return data
