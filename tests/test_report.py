"""`oryon report` on two real evaluate runs over the same rendered pairs, opened in headless Chromium:
sorted by error the first row is the worst pair, filters work, the file is self-contained."""
import json
import re

import numpy as np
import pytest

from conftest import requires_catalogs
from oryon.app.browser import find_chromium, headless_chromium
from oryon.cli import main
from oryon.data import synth
from oryon.data.scenes import SynthConfig
from oryon.errors import OryonInputError
from oryon.evaluation.report import ar_percent, build_report, load_run, worst_first
from oryon.evaluation.runner import EvalConfig, evaluate

pytestmark = requires_catalogs
requires_browser = pytest.mark.skipif(find_chromium() is None, reason="Debian chromium + chromium-driver not installed")
CFG = SynthConfig(width=320, height=240, views_per_scene=2, objects_per_scene=(3, 3), min_scenes=2,
                  pairs_per_scene=3, min_px_visib=50, layout_radius_mm=200)


@pytest.fixture(scope="module")
def runs(catalog_models, tmp_path_factory):
    """Two evaluate runs (GT correspondences, SIFT with oracle masks) over the same 4 pairs; the SIFT
    run's pair JSONs get a `mask_outcome` field as the mask-diagnosis branch writes it."""
    root = tmp_path_factory.mktemp("report")
    synth.synthesize(root / "data", "train", 4, seed=3, config=CFG, progress=False, models_from=catalog_models)
    out = []
    for method in ("gt-corr", "sift"):
        run = root / method
        evaluate(root / "data", run, EvalConfig(method=method, prior="oracle", workers=1), split="train", progress=False)
        out.append(run)
    outcomes = ["hit", "miss", "hit", "partial"]
    for path, outcome in zip(sorted((out[1] / "pairs").glob("*.json")), outcomes):
        record = json.loads(path.read_text())
        record["mask_outcome"] = {"anchor": "hit", "query": outcome}
        path.write_text(json.dumps(record))
    return out


def test_report_file_is_self_contained_and_aggregates(runs, tmp_path):
    out = tmp_path / "report.html"
    assert main(["report", str(runs[0]), str(runs[1]), "--out", str(out)]) == 0
    text = out.read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)  # nothing fetched from elsewhere
    assert text.count("data:image/png;base64,") >= 4  # both runs' sensitivity plots
    assert text.count('<img src="data:image/jpeg;base64,') >= 4 + 4  # masks per pair, poses per estimate
    sift = load_run(runs[1])
    # AR per mask outcome of the query view, computed here from the pair JSONs
    hits = [ar_percent(r) for r in sift.pairs.values() if r["mask_outcome"]["query"] == "hit"]
    table = re.search(r'<table class="data" id="ar-per-outcome-query">(.*?)</table>', text, re.S).group(1)
    hit_row = re.search(r"<tr><td>hit</td><td>(.*?)</td><td>(.*?)</td></tr>", table).groups()
    assert hit_row[0] == "-"  # the GT-corr run has no mask_outcome
    assert hit_row[1].startswith(f"{np.mean(hits):.1f} <small>({len(hits)})")
    # the run without mask_outcome alone: a note instead of the table
    assert "carry no <code>mask_outcome</code>" in build_report([runs[0]], thumbnails=False)
    with pytest.raises(OryonInputError, match="not an `oryon evaluate` output"):
        build_report([tmp_path])
    assert main(["report", str(runs[0]), "--out", str(tmp_path / "r.txt")]) == 2


@requires_browser
def test_report_in_the_browser_sorts_worst_first_and_filters(runs, tmp_path):
    from selenium.webdriver.common.by import By

    out = tmp_path / "report.html"
    assert main(["report", str(runs[1]), str(runs[0]), "--out", str(out)]) == 0
    sift, gt = load_run(runs[1]), load_run(runs[0])
    assert sift.pairs.keys() == gt.pairs.keys()
    with headless_chromium() as driver:
        driver.get(out.as_uri())
        rows = lambda: [r for r in driver.find_elements(By.CSS_SELECTOR, "#gallery tbody tr") if r.is_displayed()]
        assert len(rows()) == len(sift.pairs)  # the same pair of both runs in one row
        assert all(len(r.find_elements(By.CSS_SELECTOR, "td.run-0")) and len(r.find_elements(By.CSS_SELECTOR, "td.run-1"))
                   for r in rows())
        driver.find_element(By.CSS_SELECTOR, "th[data-key=pair]").click()  # away from the default order
        assert [int(r.get_attribute("data-pair")) for r in rows()] == sorted(sift.pairs)
        driver.find_element(By.CSS_SELECTOR, "th[data-key='mssd-1']").click()  # sort by the GT-corr run's error
        worst = worst_first(list(gt.pairs.values()))
        assert len({r["e_mssd"] for r in worst}) == len(worst)  # distinct errors: the order is a real test
        assert int(rows()[0].get_attribute("data-pair")) == worst[0]["pair_id"]
        assert [int(r.get_attribute("data-pair")) for r in rows()] == [r["pair_id"] for r in worst]
        driver.find_element(By.CSS_SELECTOR, "th[data-key='mssd-1']").click()  # again: reversed, best first
        assert [int(r.get_attribute("data-pair")) for r in rows()] == [r["pair_id"] for r in worst[::-1]]

        # filter by object, by error, and hide a method's columns
        obj = str(worst[0]["obj_id"])
        driver.execute_script("const s = document.getElementById('filter-object'); s.value = arguments[0];"
                              "s.dispatchEvent(new Event('change'));", obj)
        assert {r.get_attribute("data-obj") for r in rows()} == {obj}
        assert len(rows()) == sum(str(r["obj_id"]) == obj for r in sift.pairs.values())
        for run_index, run in (("0", sift), ("1", gt)):
            driver.execute_script("for (const [id, v] of arguments[0]) { const s = document.getElementById(id);"
                                  "s.value = v; s.dispatchEvent(new Event('change')); }",
                                  [["filter-object", ""], ["filter-error", "failed"], ["filter-run", run_index]])
            assert len(rows()) == sum(bool(r["failed"]) for r in run.pairs.values())
        driver.find_element(By.CSS_SELECTOR, ".run-toggle[value='1']").click()
        assert not any(c.is_displayed() for c in driver.find_elements(By.CSS_SELECTOR, "td.run-1"))
        assert [e for e in driver.get_log("browser") if e["level"] == "SEVERE"] == []
