"""Mask-only evaluation: cached network probabilities are reused only for the same weights."""
import pytest
import torch

from oryon.data.bop import BopDataset
from oryon.data.pairs import load_pairs, pairs_path
from oryon.evaluation.masks import ground_truth, network_probabilities, score_masks
from oryon.metrics import MASK_OUTCOMES
from oryon.pipeline import OryonPipeline
from tiny_data import make_dataset, make_models


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval-masks")
    return make_dataset(root, make_models(root))


def test_cached_probabilities_follow_the_weights(dataset, tmp_path, monkeypatch):
    ds = BopDataset(dataset, "train")
    pairs = load_pairs(pairs_path(dataset, "train"))[:2]
    pipe = OryonPipeline.from_pretrained("lite")
    calls = []
    predict = pipe.predict_probabilities
    monkeypatch.setattr(pipe, "predict_probabilities", lambda *a: calls.append(1) or predict(*a))
    cache = tmp_path / "probs.npz"
    first = network_probabilities(pipe, ds, pairs, cache=cache)
    assert len(first) == 4 and len(calls) == 2
    again = network_probabilities(pipe, ds, pairs, cache=cache)
    assert len(calls) == 2 and all((a == b).all() for a, b in zip(first, again))  # read back
    network_probabilities(pipe, ds, pairs, "name", cache=cache)
    assert len(calls) == 4  # another prompt variant
    with torch.no_grad():
        next(iter(pipe.model.trainable_state_dict().values())).add_(1.0)
    network_probabilities(pipe, ds, pairs, "name", cache=cache)
    assert len(calls) == 6  # other weights under the same model name
    row = score_masks(pipe, first, ground_truth(ds, pairs), ["mask_refine=joint"])
    assert sum(row[k] for k in MASK_OUTCOMES) == 4 and 0.0 <= row["mIoU"] <= 100.0


def test_evaluation_runs_are_tied_to_the_weights_content(tmp_path):
    from oryon.config import PipelineConfig
    from oryon.io import files_digest
    from oryon.model.pretrained import pretrained_path
    from oryon.pipeline import trained_weight_files

    shipped = pretrained_path("oryon-lite")
    assert trained_weight_files(PipelineConfig()) == [shipped]  # "lite" means the shipped file
    copy = tmp_path / "mine.safetensors"
    copy.write_bytes(shipped.read_bytes())
    assert trained_weight_files(PipelineConfig(model=str(copy))) == [copy]
    before = files_digest([copy])
    copy.write_bytes(shipped.read_bytes()[:-1] + b"\0")
    assert files_digest([copy]) != before  # what `oryon evaluate` records as weights_sha256
