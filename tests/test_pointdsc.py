"""PointDSC: equivalence with the reference implementation (XuyangBai/PointDSC) on seeded weights, loading
the release layout safely, and the solver inside `register`."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from oryon.errors import OryonInputError
from oryon.registration import RegistrationConfig, register
from oryon.registration.pointdsc import PointDSC, PointDSCConfig, get_pointdsc, load_pointdsc

REFERENCE = Path(__file__).parent / "data" / "pointdsc_reference.npz"
RELEASE_CONFIG = {"in_dim": 6, "num_layers": 12, "num_channels": 128, "num_iterations": 10, "ratio": 0.1,
                  "k": 40, "inlier_threshold": 0.1, "sigma_d": 0.1, "descriptor": "fcgf"}


def seeded_state_dict(names_shapes: dict, seed: int, sigma_d: float) -> dict:
    """The weight recipe the reference outputs were made with (tests/data/README.md), by sorted key."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, shape in sorted(names_shapes.items()):
        if name.endswith("num_batches_tracked"):
            out[name] = torch.zeros(shape, dtype=torch.int64)
            continue
        if name.endswith("running_var"):
            a = rng.uniform(0.5, 1.5, shape)
        elif name.endswith("running_mean"):
            a = rng.normal(0.0, 0.1, shape)
        elif name == "sigma_spat":
            a = np.full(shape, sigma_d)
        elif name == "sigma":
            a = rng.uniform(0.8, 1.2, shape)
        elif len(shape) == 1 and name.endswith("weight"):
            a = rng.uniform(0.5, 1.5, shape)
        elif len(shape) == 1:
            a = rng.normal(0.0, 0.1, shape)
        else:
            a = rng.normal(0.0, 1.0 / np.sqrt(np.prod(shape[1:])), shape)
        out[name] = torch.from_numpy(np.asarray(a)).float()
    return out


@pytest.fixture(scope="module")
def seeded_net():
    net = PointDSC(PointDSCConfig())
    net.load_state_dict(seeded_state_dict({k: tuple(v.shape) for k, v in net.state_dict().items()}, 0, 0.1))
    return net.eval()


@pytest.mark.parametrize("case", ["n250", "n30"])
def test_matches_reference_outputs(seeded_net, case):
    ref = np.load(REFERENCE)
    src, tgt = torch.from_numpy(ref[f"{case}_src"]), torch.from_numpy(ref[f"{case}_tgt"])
    corr = torch.cat([src, tgt], -1)
    out = seeded_net((corr - corr.mean(0))[None], src[None], tgt[None])
    np.testing.assert_allclose(out["features"][0].numpy(), ref[f"{case}_features"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(out["confidence"][0].numpy(), ref[f"{case}_confidence"], atol=1e-5, rtol=0)
    np.testing.assert_array_equal(out["seeds"][0].numpy(), ref[f"{case}_seeds"])
    if _neighbours_tie_in_fp32(seeded_net, out):
        # Random weights make many features nearly equal: the chosen seed's k-th and (k+1)-th neighbours
        # are then a tie that fp32 rounding breaks, and other CPUs (AVX512 vs AVX2 kernels) break it
        # otherwise than the machine that made the reference. Both fits must then explain the data alike.
        for key in ("initial_trans", "final_trans"):
            ours, theirs = out[key][0].numpy(), ref[f"{case}_{key}"]
            assert abs(_inlier_share(ours, src, tgt, seeded_net) - _inlier_share(theirs, src, tgt, seeded_net)) <= 0.02
            assert np.allclose(ours[:3, :3] @ ours[:3, :3].T, np.eye(3), atol=1e-5)
        return
    np.testing.assert_allclose(out["initial_trans"][0].numpy(), ref[f"{case}_initial_trans"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(out["final_trans"][0].numpy(), ref[f"{case}_final_trans"], atol=1e-5, rtol=0)


def _neighbours_tie_in_fp32(net, out) -> bool:
    """Whether the k nearest neighbours (feature space) of the seed PointDSC kept are a tie at fp32's
    resolution: the k-th and (k+1)-th distances less than 1e-6 apart."""
    feats = torch.nn.functional.normalize(out["features"][0], p=2, dim=-1)
    chosen = int((out["seed_trans"][0] - out["initial_trans"][0]).abs().flatten(1).max(1).values.argmin())
    dist = (2 - 2 * feats @ feats[out["seeds"][0, chosen]]).sort().values
    k = min(net.cfg.k, len(feats) - 1)
    return k + 1 < len(dist) and bool(dist[k + 1] - dist[k] < 1e-6)  # all neighbours taken: no tie


def _inlier_share(T: np.ndarray, src: torch.Tensor, tgt: torch.Tensor, net) -> float:
    moved = src.numpy() @ T[:3, :3].T + T[:3, 3]
    return float((np.linalg.norm(moved - tgt.numpy(), axis=1) < net.cfg.inlier_threshold).mean())


def _write_release(folder: Path, state: dict) -> Path:
    release = folder / "pointdsc" / "snapshot" / "PointDSC_3DMatch_release"
    (release / "models").mkdir(parents=True)
    (release / "config.json").write_text(json.dumps(RELEASE_CONFIG))
    torch.save(state, release / "models" / "model_best.pkl")
    return release


def test_loads_release_layout_and_registers(tmp_path, seeded_net):
    """A release folder as in pretrained_models.zip loads (folder or .pkl path); the solver recovers a
    rigid motion in mm from 60% inliers."""
    _write_release(tmp_path, seeded_net.state_dict())
    net = load_pointdsc(tmp_path)
    assert net.cfg.nms_radius == 0.1 and net.cfg.num_layers == 12
    for k, v in seeded_net.state_dict().items():
        assert torch.equal(net.state_dict()[k], v)
    ref = np.load(REFERENCE)
    P_a = ref["n250_src"].astype(np.float64) * 1000
    P_q = ref["n250_tgt"].astype(np.float64) * 1000
    cfg = RegistrationConfig(solver="pointdsc", verify=False, icp=False,
                             pointdsc_weights=str(tmp_path / "pointdsc/snapshot/PointDSC_3DMatch_release/models/model_best.pkl"))
    result = register(P_a, P_q, cfg)
    T_ref = ref["n250_final_trans"].astype(np.float64)
    assert result.success
    np.testing.assert_allclose(result.T[:3, :3], T_ref[:3, :3], atol=1e-4)
    np.testing.assert_allclose(result.T[:3, 3], T_ref[:3, 3] * 1000, atol=0.1)
    assert 0.3 < result.inliers.mean() < 0.7


def test_refuses_bad_weights(tmp_path, seeded_net):
    with pytest.raises(OryonInputError, match="needs the released weights"):
        get_pointdsc(None, allow_random=False)
    state = dict(seeded_net.state_dict())
    state.pop("classification.0.weight")
    state["extra.weight"] = torch.zeros(1)
    _write_release(tmp_path / "a", state)
    with pytest.raises(OryonInputError, match="missing: classification.0.weight.*unexpected: extra.weight"):
        load_pointdsc(tmp_path / "a")
    release = _write_release(tmp_path / "b", {})
    # a pickle with an arbitrary object: weights_only loading refuses it
    torch.save({"x": Path("/")}, release / "models" / "model_best.pkl")
    with pytest.raises(OryonInputError, match="safely"):
        load_pointdsc(release)
    with pytest.raises(OryonInputError, match="no PointDSC release"):
        load_pointdsc(tmp_path / "missing")


def test_random_weights_only_when_allowed():
    rng = np.random.default_rng(0)
    P_a = rng.uniform(-80, 80, (60, 3)) + [0, 0, 700]
    result = register(P_a, P_a + [5.0, -3.0, 20.0],
                      RegistrationConfig(solver="pointdsc", pointdsc_random_weights=True, verify=False, icp=False))
    assert result.success  # spatial consistency alone finds a pure translation, even with random weights
    np.testing.assert_allclose(result.T[:3, 3], [5.0, -3.0, 20.0], atol=0.5)
    few = register(P_a[:9], P_a[:9], RegistrationConfig(solver="pointdsc", pointdsc_random_weights=True, verify=False, icp=False))
    assert not few.success and "too few correspondences for PointDSC (9 < 10)" in few.reason
