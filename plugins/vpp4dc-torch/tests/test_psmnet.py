"""PSMNet port against the reference vectors recorded from the upstream network (KITTI 2015 weights).

Needs ``<repo>/../shared/reference/psmnet/`` (the weights file and the case A/B/C npz + json
sidecars); skipped with the missing path named when it is absent. One model is loaded for the
whole module and each case's forward pass runs once (a few seconds each on CPU).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

REFERENCE = Path(__file__).resolve().parents[3].parent / "shared" / "reference" / "psmnet"
WEIGHTS = REFERENCE / "psmnet-kitti2015.tar"
CASES = ("A", "B", "C")

_needed = [WEIGHTS] + [REFERENCE / f"psmnet.case{c}.{ext}" for c in CASES for ext in ("npz", "json")]
_absent = [p for p in _needed if not p.is_file()]
if _absent:
    pytest.skip(f"PSMNet reference data not found: {_absent[0]} is missing", allow_module_level=True)

from vpp4dc_torch.psmnet import PSMNet, PSMNetMatcher, normalize_and_pad, padded_size  # noqa: E402

from vpp4dc.errors import InputError, MissingFileError, PluginError  # noqa: E402


@pytest.fixture(scope="module")
def matcher() -> PSMNetMatcher:
    return PSMNetMatcher(weights=str(WEIGHTS), device="cpu")


@pytest.fixture(scope="module")
def results(matcher: PSMNetMatcher) -> dict[str, tuple[Any, dict, np.ndarray]]:
    """case -> (npz, json sidecar, our disparity); each forward pass runs once."""
    out: dict[str, tuple[Any, dict, np.ndarray]] = {}
    for case in CASES:
        npz = dict(np.load(REFERENCE / f"psmnet.case{case}.npz"))
        meta = json.loads((REFERENCE / f"psmnet.case{case}.json").read_text())
        disp = matcher.compute(npz["left"].astype(np.float32), npz["right"].astype(np.float32))
        out[case] = (npz, meta, disp)
    return out


@pytest.mark.parametrize("case", CASES)
def test_preprocessing_is_bit_exact(case: str) -> None:
    npz = np.load(REFERENCE / f"psmnet.case{case}.npz")
    for side in ("left", "right"):
        tensor, top, right = normalize_and_pad(npz[side].astype(np.float32))
        expected = torch.from_numpy(npz[f"input_{side}"])
        assert tensor.dtype == torch.float32
        assert tuple(tensor.shape) == tuple(expected.shape)
        assert torch.equal(tensor, expected), float((tensor - expected).abs().max())
        h, w = npz[side].shape[:2]
        assert (top, right) == (expected.shape[2] - h, expected.shape[3] - w)


def test_case_c_padding_amounts() -> None:
    meta = json.loads((REFERENCE / "psmnet.caseC.json").read_text())
    npz = np.load(REFERENCE / "psmnet.caseC.npz")
    _, top, right = normalize_and_pad(npz["left"].astype(np.float32))
    assert (top, right) == (meta["padding"]["top_pad"], meta["padding"]["right_pad"]) == (6, 8)


@pytest.mark.parametrize("case", CASES)
def test_disparity_matches_reference(results: dict, case: str) -> None:
    npz, meta, disp = results[case]
    tol = meta["tolerance_recommended"]
    ref = npz["disp"]
    assert disp.dtype == np.float32 and disp.shape == ref.shape
    assert np.isfinite(disp).all() and disp.min() >= 0.0 and disp.max() <= 191.0
    diff = np.abs(disp.astype(np.float64) - ref.astype(np.float64))
    assert diff.max() <= tol["disp_max_abs_px"], f"case {case}: max |diff| {diff.max():.3g} px"
    assert diff.mean() <= tol["disp_mean_abs_px"], f"case {case}: mean |diff| {diff.mean():.3g} px"


@pytest.mark.parametrize("case", ("A", "B"))
def test_other_upsampling_conventions_are_distinguishable(results: dict, case: str) -> None:
    """The port implements align_corners=True in both places, not the other two recorded variants."""
    npz, meta, disp = results[case]
    for name in ("disp_official_as_is", "disp_vppstereo"):
        assert np.abs(disp - npz[name]).mean() > 0.5, name


def test_info(matcher: PSMNetMatcher) -> None:
    info = matcher.info
    assert info.name == "psmnet"
    assert info.max_disparity == 191.0
    assert info.divisor == 1  # pads internally, like the reference
    assert info.uses_context is False and info.needs_gpu is False


def test_small_odd_input_is_padded_internally(matcher: PSMNetMatcher) -> None:
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (37, 53, 3)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    left_copy, right_copy = left.copy(), right.copy()
    assert padded_size(37, 53) == (256, 256)
    disp = matcher.compute(left, right, context=left)
    assert disp.shape == (37, 53) and disp.dtype == np.float32
    assert np.isfinite(disp).all() and (disp >= 0).all()
    np.testing.assert_array_equal(left, left_copy)
    np.testing.assert_array_equal(right, right_copy)


def test_gray_and_mismatched_inputs(matcher: PSMNetMatcher) -> None:
    gray = np.zeros((8, 8, 1), np.float32)
    tensor, _, _ = normalize_and_pad(gray)
    assert tuple(tensor.shape) == (1, 3, 256, 256)
    with pytest.raises(InputError, match="differ in shape"):
        matcher.compute(np.zeros((8, 8, 3), np.float32), np.zeros((8, 9, 3), np.float32))


# ---------------------------------------------------------------------------- weights loading


def test_weights_required() -> None:
    with pytest.raises(InputError, match="weights=... is required"):
        PSMNetMatcher(weights=None)  # type: ignore[arg-type]


def test_missing_weights_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.tar"
    with pytest.raises(MissingFileError, match="does not exist"):
        PSMNetMatcher(weights=str(missing))


class _Payload:
    """Unpickling this calls ``open(marker, "w")``, i.e. creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (open, (str(self.marker), "w"))


def test_malicious_pickle_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.tar"
    torch.save({"state_dict": _Payload(marker)}, evil)
    with pytest.raises(PluginError, match="refused to load"):
        PSMNetMatcher(weights=str(evil))
    assert not marker.exists()
    # the payload is real: an unsafe load would have created the marker
    probe = tmp_path / "probe"
    unsafe = tmp_path / "unsafe.tar"
    torch.save({"state_dict": _Payload(probe)}, unsafe)
    torch.load(unsafe, weights_only=False)
    assert probe.exists()
    assert not marker.exists()


def test_wrong_keys_are_reported(tmp_path: Path) -> None:
    bad = tmp_path / "wrong.pth"
    torch.save({"state_dict": {"module.foo.weight": torch.zeros(3)}}, bad)
    with pytest.raises(PluginError, match="does not fit the model") as err:
        PSMNetMatcher(weights=str(bad))
    assert "missing key" in str(err.value) and "foo.weight" in str(err.value)


def test_wrong_shape_is_reported(tmp_path: Path) -> None:
    state = {k: v.clone() for k, v in PSMNet().state_dict().items() if not k.endswith("num_batches_tracked")}
    state["classif3.2.weight"] = torch.zeros(2, 32, 3, 3, 3)
    bad = tmp_path / "shape.pth"
    torch.save(state, bad)
    with pytest.raises(PluginError, match="shape mismatch"):
        PSMNetMatcher(weights=str(bad))


def test_not_a_state_dict(tmp_path: Path) -> None:
    bad = tmp_path / "list.pth"
    torch.save([1, 2, 3], bad)
    with pytest.raises(PluginError, match="state dict"):
        PSMNetMatcher(weights=str(bad))


# ---------------------------------------------------------------------------- registry


def test_create_through_registry() -> None:
    from vpp4dc.matching.registry import create_matcher

    m = create_matcher("psmnet", weights=str(WEIGHTS), device="cpu")
    assert isinstance(m, PSMNetMatcher)
    assert m.info.name == "psmnet"
    assert not m.model.training
