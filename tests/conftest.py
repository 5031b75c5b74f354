"""Shared fixtures: a few real Sweet Home 3D models imported once per test session."""
import os

# The test session is a host application: like the `oryon` command (oryon.cli.main), it turns off
# OpenMP's busy-waiting, which slows small torch ops on a loaded 2-core CPU by up to 40x.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402

from oryon.data.assets import import_catalogs  # noqa: E402
from oryon.data.catalog import CATALOG_DIR, AssetConfig  # noqa: E402

# Without the Debian catalogs these tests are skipped on a developer's machine, but in CI (CI=true) they
# run and fail: a CI without the catalogs must not pass by hiding the end-to-end tests.
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")
requires_catalogs = pytest.mark.skipif(not IN_CI and not any(CATALOG_DIR.glob("*.sh3f")),
                                       reason="Debian sweethome3d-furniture not installed (scripts/setup.sh)")
CATALOG_OBJECTS = ["KatorLegaz#28", "KatorLegaz#34", "Scopia#118", "KatorLegaz#87"]  # mug, plate, medicine box, bottle


@pytest.fixture(scope="session")
def catalog_models(tmp_path_factory):
    """models/ folder (BOP) with CATALOG_OBJECTS, all in the train split."""
    folder = tmp_path_factory.mktemp("assets") / "models"
    import_catalogs(folder, AssetConfig(heldout_categories=(), test_every=10 ** 6), only=CATALOG_OBJECTS)
    return folder
