"""IGEV-Stereo port vs. the reference vectors of the official code (random but fixed weights).

Tolerances (from the reference README): disparity max abs diff <= 1e-3 px; hooked intermediates
max|diff| / max|ref| <= 1e-4. Run with default torch flags (no oneDNN/MKL pinning), so exact
agreement is not required; with ``MKL_CBWR=AUTO,STRICT``, ``torch.backends.mkldnn.enabled=False``
and 2 threads the port reproduces every stored array bit for bit on the reference CPU.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from pipeline_smoke import complete_small_frame  # noqa: E402
from vpp4dc_torch.igev_stereo import IGEVStereo, IGEVStereoMatcher, groupwise_volume  # noqa: E402

from vpp4dc.errors import InputError, MissingFileError, PluginError  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402

REF = Path(__file__).resolve().parents[3].parent / "shared" / "reference"
W_IGEV = REF / "igev-stereo.random.pth"
W_RAFT = REF / "raftstereo-default.random.pth"
NPZ = "igev-stereo.caseA.npz"

DISP_TOL = 1e-3
REL_TOL = 1e-4
ITERS = (1, 4)

pytestmark = [
    pytest.mark.shared,
    pytest.mark.skipif(not REF.is_dir(), reason=f"reference vectors not found: {REF} is missing"),
]


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a.astype(np.float32).transpose(2, 0, 1)))[None]


def _reference_names() -> list[str]:
    if not REF.is_dir():
        return []
    with np.load(REF / NPZ) as z:
        return [k for k in z.files if k not in ("left", "right")]


@pytest.fixture(scope="module")
def matcher() -> IGEVStereoMatcher:
    return IGEVStereoMatcher(weights=str(W_IGEV), iters=4, device="cpu")


@pytest.fixture(scope="module")
def case(matcher) -> tuple[dict, dict]:
    """Our arrays (iters 1 and 4 as separate calls, intermediates from the iters=1 call) and the reference."""
    ref = dict(np.load(REF / NPZ))
    left, right = _t(ref["left"]), _t(ref["right"])
    ours: dict[str, np.ndarray] = {}
    for it in ITERS:
        rec: dict[str, torch.Tensor] = {}
        up = matcher.run(left, right, iters=it, record=rec)
        ours[f"disp_up_iters{it}"] = up.numpy()
        ours[f"disp_low_iters{it}"] = rec.pop("disp_low").numpy()
        if it == 1:
            ours.update({k: v.numpy() for k, v in rec.items()})
    return ours, ref


@pytest.mark.parametrize("name", _reference_names())
def test_matches_reference(case, name):
    ours, ref = case
    if name not in ours:
        pytest.fail(f"{name}: the port does not record it")
    a, b = ours[name], ref[name]
    assert a.shape == b.shape, f"{name}: shape {a.shape} vs reference {b.shape}"
    assert a.dtype == np.float32
    diff = float(np.abs(a.astype(np.float64) - b).max())
    if name.startswith("disp_") or name == "init_disp":
        assert diff <= DISP_TOL, f"{name}: max abs diff {diff:g} px > {DISP_TOL:g}"
    else:
        rel = diff / float(np.abs(b).max())
        assert rel <= REL_TOL, f"{name}: max rel diff {rel:g} > {REL_TOL:g}"


def test_every_reference_array_is_compared():
    names = set(_reference_names())
    assert {"disp_up_iters1", "disp_up_iters4", "disp_low_iters1", "disp_low_iters4", "init_disp",
            "geo_feat_iter0", "classifier", "feature_left_3"} <= names


def test_groupwise_volume_planes_beyond_width_are_zero():
    g = torch.Generator().manual_seed(0)
    left, right = torch.randn(1, 16, 3, 5, generator=g), torch.randn(1, 16, 3, 5, generator=g)
    vol = groupwise_volume(left, right, 8, 4)
    assert vol.shape == (1, 4, 8, 3, 5)
    assert (vol[:, :, 5:] == 0).all()
    for d in range(5):
        expect = (left[..., d:] * right[..., : 5 - d]).view(1, 4, 4, 3, 5 - d).mean(2)
        torch.testing.assert_close(vol[:, :, d, :, d:], expect)
        assert (vol[:, :, d, :, :d] == 0).all()


def test_checkpoint_key_names_match_the_reference_key_list():
    listed = []
    for line in (REF / "keys" / "igev_keys.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, shape = line.split("\t")[:2]
        listed.append((name.removeprefix("module."), shape))
    ours = [(k, str(tuple(v.shape))) for k, v in IGEVStereo().state_dict().items()]
    assert sorted(ours) == sorted(listed)


def test_compute_returns_positive_disparity(matcher, case):
    m = copy.copy(matcher)
    m.iters = 1
    z = np.load(REF / NPZ)
    left, right = z["left"].astype(np.float32), z["right"].astype(np.float32)
    before = left.copy()
    disp = m.compute(left, right, context=left)  # context is ignored
    assert np.array_equal(left, before)
    assert disp.shape == (96, 160) and disp.dtype == np.float32
    assert np.abs(disp - z["disp_up_iters1"][0, 0]).max() <= DISP_TOL
    assert np.isfinite(disp).all() and (disp >= 0).all()


def test_compute_sets_negative_disparities_to_nan(matcher):
    m = copy.copy(matcher)
    fake = torch.linspace(-5, 5, 64 * 64).reshape(1, 1, 64, 64)
    m.run = lambda lt, rt: fake  # type: ignore[method-assign]
    disp = m.compute(np.zeros((64, 64, 3), np.float32), np.zeros((64, 64, 3), np.float32))
    expect = fake[0, 0].numpy()
    assert np.isnan(disp[expect < 0]).all()
    assert np.array_equal(disp[expect >= 0], expect[expect >= 0])


def test_compute_pads_any_size_and_crops_back(matcher):
    m = copy.copy(matcher)
    m.iters = 1
    g = np.random.default_rng(0)
    left = g.uniform(0, 255, (45, 71, 3)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    disp = m.compute(left, right)
    assert disp.shape == (45, 71) and disp.dtype == np.float32
    assert not np.isinf(disp).any() and (disp[np.isfinite(disp)] >= 0).all()
    grey = m.compute(left[..., :1], right[..., :1])
    assert grey.shape == (45, 71)
    # padding splits evenly and replicates (the official demo's padder): same as padding by hand
    lt = np.pad(left, ((9, 10), (12, 13), (0, 0)), mode="edge")
    rt = np.pad(right, ((9, 10), (12, 13), (0, 0)), mode="edge")
    full = m.compute(lt, rt)
    np.testing.assert_allclose(full[9:54, 12:83], disp, atol=DISP_TOL)
    with pytest.raises(InputError, match="differ in shape"):
        m.compute(left, right[:40])


def test_info(matcher):
    info = matcher.info
    assert info.name == "igev-stereo" and info.divisor == 32 and not info.uses_context


def test_weight_loading_errors_are_clear(tmp_path):
    with pytest.raises(InputError, match="weights=... is required"):
        IGEVStereoMatcher(weights=None)  # type: ignore[arg-type]
    with pytest.raises(MissingFileError, match="does not exist"):
        IGEVStereoMatcher(weights=str(tmp_path / "nope.pth"))
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(PluginError, match="refused to load"):
        IGEVStereoMatcher(weights=str(bad))
    with pytest.raises(PluginError, match="igev-stereo: checkpoint .* does not fit the model.*missing"):
        IGEVStereoMatcher(weights=str(W_RAFT))
    # one tensor of the right checkpoint with a wrong shape
    state = torch.load(W_IGEV, map_location="cpu", weights_only=True)
    state["module.classifier.weight"] = torch.zeros(1, 8, 3, 3, 1, dtype=torch.float16)
    wrong = tmp_path / "wrong.pth"
    torch.save(state, wrong)
    with pytest.raises(PluginError, match="shape mismatch.*classifier.weight"):
        IGEVStereoMatcher(weights=str(wrong))
    with pytest.raises(InputError, match="iters"):
        IGEVStereoMatcher(weights=str(W_IGEV), iters=0)


def test_registered_and_runs_in_the_pipeline():
    m = create_matcher("igev-stereo", weights=str(W_IGEV), iters=1, device="cpu")
    assert isinstance(m, IGEVStereoMatcher)
    assert m.info.name == "igev-stereo" and m.info.divisor == 32 and not m.info.uses_context
    complete_small_frame(m)
