"""`oryon paper-table` end to end on the hand-written REAL275 and Toyota-Light fixtures
(lite model, random PointDSC weights: the numbers mean nothing, the plumbing is what is tested)."""
import json

import pytest

from oryon.cli import main
from oryon.data.paper_pairs import import_pairs
from oryon.data.real275 import convert_real275
from paper_fixtures import write_nocs, write_oryon_data, write_tyol


@pytest.fixture(scope="module")
def paper_data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("paper")
    zip_path = write_oryon_data(tmp / "oryon_data.zip")
    real275 = tmp / "real275"
    convert_real275(write_nocs(tmp / "nocs"), real275, progress=False)
    import_pairs(zip_path, "real275", real275)
    tyol = write_tyol(tmp / "tyol", shrink=2)
    import_pairs(zip_path, "tyol", tyol)
    return real275, tyol


def test_paper_table_runs_end_to_end(paper_data, tmp_path, capsys):
    real275, tyol = paper_data
    out = tmp_path / "table.md"
    argv = ["paper-table", "--real275", str(real275), "--tyol", str(tyol), "--out", str(out), "--model", "lite",
            "--limit", "1", "--workers", "1", "--set", "registration.pointdsc_random_weights=true"]
    assert main(argv) == 0
    text = out.read_text()
    assert "random weights: these numbers mean nothing" in text
    for title in ("REAL275 (paper Table 1)", "Toyota-Light (paper Table 2)"):
        assert title in text
    # our row and the paper's row for each of the four experiments, in the paper's order
    lines = [line for line in text.splitlines() if line.startswith("| ") and line[2:5] not in ("Met", ":--")]
    assert [line.split(" | ")[0] for line in lines[:8]] == [
        "| SIFT (this run, 1 pairs)", "| SIFT (paper)", "| SIFT (this run, 1 pairs)", "| SIFT (paper)",
        "| Oryon (this run, 1 pairs)", "| Oryon (paper)", "| Oryon (this run, 1 pairs)", "| Oryon (paper)"]
    assert "| Oryon (paper) | Ours | 32.2 | 23.6 | 36.6 | 36.4 | 24.3 | 66.5 |" in text
    assert "| SIFT (paper) | Ours | 27.2 | 5.7 | 35.4 | 40.6 | 9.9 | 68.1 |" in text
    # each row really ran with PointDSC and the authors' SIFT; oracle rows have mIoU 100
    runs = tmp_path / "table-runs"
    summary = json.loads((runs / "real275" / "sift-oracle" / "summary.json").read_text())
    assert summary["solver"] == "PointDSC" and summary["method"] == "SIFT (paper)" and summary["mIoU"] == 100.0
    config = json.loads((runs / "tyol" / "oryon-predicted" / "config.json").read_text())["config"]
    assert config["pipeline"]["registration"]["solver"] == "pointdsc" and config["sift"]["mode"] == "paper"
    assert not config["pipeline"]["registration"]["verify"] and config["pipeline"]["matching"]["descriptor"] == "visual"


def test_paper_table_needs_pointdsc_weights(paper_data, tmp_path, capsys):
    real275, _ = paper_data
    assert main(["paper-table", "--real275", str(real275), "--out", str(tmp_path / "t.md"), "--model", "lite",
                 "--limit", "1", "--workers", "1"]) == 2
    assert "pointdsc solver needs the released weights" in capsys.readouterr().err
