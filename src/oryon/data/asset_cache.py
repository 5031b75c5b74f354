"""The imported catalogs, cached once per import config and linked into each dataset."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from oryon.data.assets import import_catalogs
from oryon.data.catalog import AssetConfig, config_fingerprint


def copy_models(src: str | Path, dst: str | Path) -> None:
    """Copy an imported models folder (hard links where possible) into a dataset."""
    src, dst = Path(src), Path(dst)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, copy_function=_link_or_copy)
    if dst.exists():
        shutil.rmtree(dst)
    tmp.replace(dst)


def _link_or_copy(a, b):
    try:
        Path(b).hardlink_to(a)
    except OSError:
        shutil.copy2(a, b)


def cache_dir() -> Path:
    """Where imported catalogs are cached ($ORYON_CACHE, default ~/.cache/oryon)."""
    return Path(os.environ.get("ORYON_CACHE", Path.home() / ".cache" / "oryon"))


def cached_catalog_models(config: AssetConfig = AssetConfig(), progress: bool = False) -> Path:
    """Import the catalogs once per config into the cache; returns the cached models folder."""
    folder = cache_dir() / f"sh3d-models-{config_fingerprint(config, None)}"
    import_catalogs(folder, config, progress=progress)
    return folder
