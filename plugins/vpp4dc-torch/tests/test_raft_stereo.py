"""RAFT-Stereo port vs. the reference vectors of the official code (random but fixed weights).

Tolerances (from the reference README): flow max abs diff <= 1e-3 px; hooked intermediates
max|diff| / max|ref| <= 1e-4. Run with default torch flags (no oneDNN/MKL pinning), so exact
agreement is not required, though on the reference CPU it is usually reached.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from pipeline_smoke import complete_small_frame  # noqa: E402
from vpp4dc_torch.raft_stereo import RAFTStereoMatcher  # noqa: E402

from vpp4dc.errors import InputError, MissingFileError, PluginError  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402

REF = Path(__file__).resolve().parents[3].parent / "shared" / "reference"
W_DEFAULT = REF / "raftstereo-default.random.pth"
W_REALTIME = REF / "raftstereo-realtime.random.pth"

FLOW_TOL = 1e-3
REL_TOL = 1e-4
ITERS = (1, 4)

pytestmark = [
    pytest.mark.shared,
    pytest.mark.skipif(not REF.is_dir(), reason=f"reference vectors not found: {REF} is missing"),
]


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a.astype(np.float32).transpose(2, 0, 1)))[None]


def _variant(base: RAFTStereoMatcher, **attrs) -> RAFTStereoMatcher:
    """A shallow copy sharing ``base``'s loaded network (saves re-reading the weights)."""
    m = copy.copy(base)
    for k, v in attrs.items():
        setattr(m, k, v)
    return m


def _run_case(matcher: RAFTStereoMatcher, npz: str, inputs: str | None = None, corr: str | None = None
              ) -> tuple[dict, dict]:
    """Our arrays (iters 1 and 4, plus intermediates from iters=1) and the reference arrays."""
    ref = dict(np.load(REF / npz))
    src = ref if inputs is None else dict(np.load(REF / inputs))
    left, right = _t(src["left"]), _t(src["right"])
    ctx = _t(src["context"]) if "context" in src else None
    ours: dict[str, np.ndarray] = {}
    for it in ITERS:
        rec: dict[str, torch.Tensor] = {} if it == 1 else None  # type: ignore[assignment]
        low, up = matcher.run(left, right, ctx, iters=it, record=rec, corr=corr)
        ours[f"flow_low_iters{it}"] = low.numpy()
        ours[f"flow_up_iters{it}"] = up.numpy()
        if rec:
            ours.update({k: v.numpy() for k, v in rec.items()})
    return ours, ref


def _compare(ours: dict, ref: dict, name: str) -> float:
    if name not in ours:
        pytest.fail(f"{name}: the port does not record it")
    a, b = ours[name], ref[name]
    assert a.shape == b.shape, f"{name}: shape {a.shape} vs reference {b.shape}"
    assert a.dtype == np.float32
    diff = float(np.abs(a.astype(np.float64) - b).max())
    if name.startswith("flow_"):
        assert diff <= FLOW_TOL, f"{name}: max abs diff {diff:g} px > {FLOW_TOL:g}"
    else:
        rel = diff / float(np.abs(b).max())
        assert rel <= REL_TOL, f"{name}: max rel diff {rel:g} > {REL_TOL:g}"
    return diff


def _reference_names(npz: str) -> list[str]:
    if not REF.is_dir():
        return []
    with np.load(REF / npz) as z:
        skip = {"left", "right", "context", "gt_disp", "hint_xy_xr", "hint_disp", "hint_rgb", "hint_used"}
        return [k for k in z.files if k not in skip and not k.startswith("disp_up")]


@pytest.fixture(scope="module")
def default_matcher() -> RAFTStereoMatcher:
    return RAFTStereoMatcher(weights=str(W_DEFAULT), iters=4, device="cpu")


@pytest.fixture(scope="module")
def default_case(default_matcher):
    return _run_case(default_matcher, "raftstereo-default.caseA.npz")


@pytest.fixture(scope="module")
def vppdc_case(default_matcher):
    return _run_case(_variant(default_matcher, context_variant=True), "vppdc.caseB.npz")


@pytest.fixture(scope="module")
def vppdc_normalize_case(default_matcher):
    m = _variant(default_matcher, context_variant=True, normalize=True)
    return _run_case(m, "vppdc.caseB.normalize.npz", inputs="vppdc.caseB.npz")


@pytest.fixture(scope="module")
def realtime_matcher() -> RAFTStereoMatcher:
    return RAFTStereoMatcher(weights=str(W_REALTIME), config="realtime", iters=1, device="cpu")


@pytest.fixture(scope="module")
def realtime_case(realtime_matcher):
    return _run_case(realtime_matcher, "raftstereo-realtime.caseA.npz")


@pytest.fixture(scope="module")
def alt_case(default_matcher):
    return _run_case(default_matcher, "raftstereo-default.caseA.npz", corr="alt")


@pytest.mark.parametrize("name", _reference_names("raftstereo-default.caseA.npz"))
def test_default_config_matches_reference(default_case, name):
    _compare(*default_case, name)


@pytest.mark.parametrize("name", _reference_names("vppdc.caseB.npz"))
def test_vppdc_context_variant_matches_reference(vppdc_case, name):
    _compare(*vppdc_case, name)


@pytest.mark.parametrize("name", _reference_names("vppdc.caseB.normalize.npz"))
def test_vppdc_normalize_matches_reference(vppdc_normalize_case, name):
    _compare(*vppdc_normalize_case, name)


@pytest.mark.parametrize("name", _reference_names("raftstereo-realtime.caseA.npz"))
def test_realtime_config_matches_reference(realtime_case, name):
    _compare(*realtime_case, name)


@pytest.mark.parametrize("name", ["corr_iter0", "flow_low_iters1", "flow_up_iters1", "flow_low_iters4",
                                  "flow_up_iters4"])
def test_alt_correlation_matches_reg_and_reference(alt_case, default_case, name):
    _compare(*alt_case, name)
    # the official 'alt' vs 'reg' study: <= 8.8e-6 px at iters=4, corr <= 6e-7 rel; allow 10x
    a, r = alt_case[0][name], default_case[0][name]
    diff = float(np.abs(a - r).max())
    limit = 6e-6 * float(np.abs(r).max()) if name == "corr_iter0" else 1e-4
    assert diff <= limit, f"{name}: alt vs reg {diff:g} > {limit:g}"


def test_reference_crosscheck_vppdc_equals_default_when_context_is_left(default_matcher):
    """README cross-check: vppdc with context = left and normalize=True is RAFT default."""
    m = _variant(default_matcher, context_variant=True, normalize=True)
    z = np.load(REF / "raftstereo-default.caseA.npz")
    _, up = m.run(_t(z["left"]), _t(z["right"]), _t(z["left"]), iters=1)
    assert float(np.abs(up.numpy() - z["flow_up_iters1"]).max()) <= FLOW_TOL


def test_compute_returns_negated_flow_with_nan_for_negative(default_matcher):
    z = np.load(REF / "raftstereo-default.caseA.npz")
    m = default_matcher
    left, right = z["left"].astype(np.float32), z["right"].astype(np.float32)
    before = left.copy()
    disp = m.compute(left, right)
    assert np.array_equal(left, before)
    assert disp.shape == (96, 160) and disp.dtype == np.float32
    expect = -z["flow_up_iters4"][0, 0]
    pos = expect >= 0
    assert np.isnan(disp[~pos]).all()
    assert np.abs(disp[pos] - expect[pos]).max() <= FLOW_TOL
    assert not np.isinf(disp).any() and (disp[np.isfinite(disp)] >= 0).all()


@pytest.mark.parametrize("which", ["default", "realtime"])
def test_compute_pads_any_size_and_crops_back(which, default_matcher, realtime_matcher):
    m = _variant(default_matcher, iters=1) if which == "default" else realtime_matcher
    g = np.random.default_rng(0)
    left = g.uniform(0, 255, (45, 71, 3)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    disp = m.compute(left, right)
    assert disp.shape == (45, 71) and disp.dtype == np.float32
    grey = m.compute(left[..., :1], right[..., :1])
    assert grey.shape == (45, 71)
    # padding splits evenly and replicates: the same as padding by hand, then cropping
    lt = np.pad(left, ((9, 10), (12, 13), (0, 0)), mode="edge")
    rt = np.pad(right, ((9, 10), (12, 13), (0, 0)), mode="edge")
    full = m.compute(lt, rt)
    np.testing.assert_allclose(full[9:54, 12:83], disp, atol=FLOW_TOL)


def test_context_variant_needs_context(default_matcher):
    m = _variant(default_matcher, context_variant=True, iters=1)
    img = np.zeros((32, 32, 3), np.float32)
    with pytest.raises(InputError, match="context"):
        m.compute(img, img)
    assert m.compute(img, img, context=img + 100).shape == (32, 32)


def test_weight_loading_errors_are_clear(tmp_path):
    with pytest.raises(InputError, match="weights=... is required"):
        RAFTStereoMatcher(weights=None)  # type: ignore[arg-type]
    with pytest.raises(MissingFileError, match="does not exist"):
        RAFTStereoMatcher(weights=str(tmp_path / "nope.pth"))
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(PluginError, match="refused to load"):
        RAFTStereoMatcher(weights=str(bad))
    # realtime weights into the default model: names missing keys / shape mismatches
    with pytest.raises(PluginError, match="does not fit the model.*(missing|shape)"):
        RAFTStereoMatcher(weights=str(W_REALTIME), config="default")
    with pytest.raises(PluginError, match="does not fit the model"):
        RAFTStereoMatcher(weights=str(W_DEFAULT), config="realtime")
    with pytest.raises(InputError, match="config"):
        RAFTStereoMatcher(weights=str(W_DEFAULT), config="huge")  # not a config ("fast" is one since the v2 candidates)
    with pytest.raises(InputError, match="corr"):
        RAFTStereoMatcher(weights=str(W_DEFAULT), corr="cuda")
    with pytest.raises(InputError, match="iters"):
        RAFTStereoMatcher(weights=str(W_DEFAULT), iters=0)


def test_checkpoint_key_names_match_the_reference_key_lists():
    from vpp4dc_torch.raft_stereo import RAFTStereo

    for config, keys in (("default", "raft_keys_default.txt"), ("realtime", "raft_keys_realtime.txt")):
        listed = []
        for line in (REF / "keys" / keys).read_text().splitlines():
            if line.startswith("#") or not line.strip():
                continue
            name, shape = line.split("\t")[:2]
            listed.append((name.removeprefix("module."), shape))
        ours = [(k, str(tuple(v.shape))) for k, v in RAFTStereo(config).state_dict().items()]
        assert sorted(ours) == sorted(listed)


def test_registered_and_runs_in_the_pipeline():
    m = create_matcher("raft-stereo", weights=str(W_DEFAULT), iters=1, device="cpu")
    assert isinstance(m, RAFTStereoMatcher)
    assert m.info.name == "raft-stereo" and m.info.divisor == 32 and not m.info.uses_context
    complete_small_frame(m)

    ctx = create_matcher("raft-stereo", weights=str(W_DEFAULT), context_variant=True, iters=1, device="cpu")
    assert ctx.info.uses_context
    complete_small_frame(ctx)


def test_narrow_frames_where_a_pyramid_level_is_one_column_wide(realtime_matcher):
    """Realtime config, 64x96: the last correlation level is 1 column wide, where the official
    code divides by zero and returns NaN everywhere; 64x32 would pool it to 0 columns."""
    import torch

    g = torch.Generator().manual_seed(0)
    left, right = torch.rand(1, 3, 64, 96, generator=g) * 255, torch.rand(1, 3, 64, 96, generator=g) * 255
    _, flow_up = realtime_matcher.run(left, right, iters=2)
    assert torch.isfinite(flow_up).all()
    img = np.random.default_rng(0).uniform(0, 255, (40, 30, 3)).astype(np.float32)
    out = realtime_matcher.compute(img, np.roll(img, -2, axis=1))  # padded to 64 columns inside
    assert out.shape == (40, 30) and out.dtype == np.float32
