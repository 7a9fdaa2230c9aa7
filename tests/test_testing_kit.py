"""The matcher conformance kit (vpp4dc.testing): passes on sgm/bm, catches broken matchers."""

from __future__ import annotations

import argparse
import io
import subprocess
import sys

import attrs
import numpy as np
import pytest

from vpp4dc.matching import opencv_matchers as vpp4dc_opencv
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.testing import CHECKS, CheckResult, check_matcher, parametrize_with_checks
from vpp4dc.testing.cli import add_command

FAST = {"num_disparities": 32}
ALL = list(CHECKS)


def _statuses(results: list[CheckResult]) -> dict[str, str]:
    return {r.check: r.status for r in results}


def _failed(results: list[CheckResult]) -> dict[str, str]:
    return {r.check: r.message for r in results if r.status == "fail"}


# --------------------------------------------------------------------------- good matchers


def test_checks_registry_order() -> None:
    assert ALL == [
        "signature", "output_contract", "inputs_not_modified", "odd_sizes", "constant_shift",
        "virtual_pattern_plane", "deterministic", "picklable", "recreatable_from_name", "info_honest", "batch",
    ]
    for fn in CHECKS.values():
        assert fn.__doc__ and fn.__doc__.strip()


@pytest.mark.parametrize("name", ["sgm", "bm"])
def test_kit_passes_on_opencv_matchers(name: str) -> None:
    results = check_matcher(name, options=FAST)
    assert [r.check for r in results] == ALL
    assert _statuses(results) == {c: "skip" if c == "batch" else "pass" for c in ALL}  # no compute_batch
    assert all(r.seconds >= 0 for r in results)


def test_object_skips_recreatable_from_name() -> None:
    results = check_matcher(vpp4dc_opencv.SGMMatcher(**FAST))
    st = _statuses(results)
    assert st.pop("recreatable_from_name") == "skip" and st.pop("batch") == "skip"
    assert set(st.values()) == {"pass"}
    skip = next(r for r in results if r.check == "recreatable_from_name")
    assert "registry name" in skip.reason


def test_options_with_object_is_an_error() -> None:
    with pytest.raises(TypeError, match="options"):
        check_matcher(vpp4dc_opencv.SGMMatcher(**FAST), options=FAST)


# --------------------------------------------------------------------------- broken matchers


class _Base:
    """A working matcher (SGM, 32 disparities) for the broken variants to override."""

    def __init__(self) -> None:
        self._sgm = vpp4dc_opencv.SGMMatcher(**FAST)

    @property
    def info(self) -> MatcherInfo:
        return attrs.evolve(self._sgm.info, name=type(self).__name__)

    def compute(self, left, right, *, context=None, hints=None):
        return self._sgm.compute(left, right)


class WrongDtype(_Base):
    def compute(self, left, right, *, context=None, hints=None):
        return super().compute(left, right).astype(np.float64)


class NegativeSentinel(_Base):
    def compute(self, left, right, *, context=None, hints=None):
        out = super().compute(left, right)
        out[np.isnan(out)] = -1.0  # "no estimate" as -1 instead of NaN
        return out


class MutatesInput(_Base):
    def compute(self, left, right, *, context=None, hints=None):
        out = super().compute(left, right)
        np.clip(left, 0.0, 254.0, out=left)  # in-place normalisation of the caller's array
        return out


class CropsToMultiple(_Base):
    """Declares divisor=1 but works on a multiple-of-16 crop and returns it."""

    def compute(self, left, right, *, context=None, hints=None):
        h, w = left.shape[:2]
        h16, w16 = h - h % 16, w - w % 16
        return super().compute(left[:h16, :w16], right[:h16, :w16])


class Nondeterministic(_Base):
    def compute(self, left, right, *, context=None, hints=None):
        out = super().compute(left, right)
        return (out + np.random.default_rng().uniform(0.0, 1e-3, out.shape)).astype(np.float32)


class SecretlyUsesContext(_Base):
    def compute(self, left, right, *, context=None, hints=None):
        out = super().compute(left, right)
        if context is not None:
            out = out + np.float32(context.mean() / 100.0)
        return out


BROKEN = [
    (WrongDtype, {"output_contract": "dtype float64"}),
    (NegativeSentinel, {"output_contract": "negative"}),
    (MutatesInput, {"inputs_not_modified": "read-only"}),
    (CropsToMultiple, {"odd_sizes": "shape"}),
    (Nondeterministic, {"deterministic": "differ"}),
    (SecretlyUsesContext, {"info_honest": "uses_context is False"}),
]


@pytest.mark.parametrize(("cls", "expected"), BROKEN, ids=[c.__name__ for c, _ in BROKEN])
def test_broken_matchers_fail_exactly_their_checks(cls, expected: dict[str, str]) -> None:
    results = check_matcher(cls(), on_fail="return")
    failed = _failed(results)
    assert set(failed) == set(expected), failed
    for check, words in expected.items():
        assert check in failed[check] and words in failed[check], failed[check]
    others = {r.check: r.status for r in results if r.check not in expected}
    assert others.pop("recreatable_from_name") == "skip" and others.pop("batch") == "skip"
    assert set(others.values()) == {"pass"}, others


def test_mutation_also_caught_by_byte_comparison() -> None:
    class CopiesThenMutates(_Base):
        def compute(self, left, right, *, context=None, hints=None):
            out = super().compute(left, right)
            if left.flags.writeable:  # dodges the read-only pass
                left[0, 0, 0] += 1.0
            return out

    results = check_matcher(CopiesThenMutates(), on_fail="return", checks=["inputs_not_modified"])
    assert results[0].status == "fail"
    assert "modified its 'left' input" in results[0].message


def test_max_disparity_lie_is_caught() -> None:
    class Overclaims(_Base):
        @property
        def info(self) -> MatcherInfo:
            return attrs.evolve(super().info, max_disparity=3.0)

    (r,) = check_matcher(Overclaims(), on_fail="return", checks=["info_honest"])
    assert r.status == "fail" and "max_disparity=3" in r.message


def test_wrong_info_type_is_caught() -> None:
    class DictInfo(_Base):
        info = {"name": "x"}

    (r,) = check_matcher(DictInfo(), on_fail="return", checks=["info_honest"])
    assert r.status == "fail" and "MatcherInfo" in r.message


def test_expected_failures_become_xfail() -> None:
    results = check_matcher(WrongDtype(), expected_failures={"output_contract": "float64 on purpose"})
    r = next(r for r in results if r.check == "output_contract")
    assert r.status == "xfail"
    assert r.reason.startswith("float64 on purpose") and "dtype float64" in r.reason
    with pytest.raises(ValueError, match="unknown checks"):
        check_matcher(WrongDtype(), expected_failures={"no_such_check": "x"})


def test_on_fail_modes() -> None:
    with pytest.raises(AssertionError, match="output_contract"):
        check_matcher(WrongDtype(), on_fail="raise")
    with pytest.warns(UserWarning, match="output_contract"):
        res = check_matcher(WrongDtype(), on_fail="warn")
    assert _statuses(res)["output_contract"] == "fail"
    with pytest.raises(ValueError, match="on_fail"):
        check_matcher(WrongDtype(), on_fail="ignore")


class GPUOnly(_Base):
    @property
    def info(self) -> MatcherInfo:
        return attrs.evolve(super().info, needs_gpu=True)

    def compute(self, left, right, *, context=None, hints=None):
        raise RuntimeError("CUDA required")


def test_needs_gpu_without_gpu_skips_heavy_checks(monkeypatch: pytest.MonkeyPatch) -> None:
    import vpp4dc.testing as kit

    monkeypatch.setattr(kit, "_gpu_status", lambda: (False, "torch.cuda.is_available() is False"))

    st = _statuses(check_matcher(GPUOnly()))
    assert st["picklable"] == "pass" and st["info_honest"] == "pass"
    assert {c for c, s in st.items() if s == "skip"} == set(ALL) - {"signature", "picklable", "info_honest"}
    r = check_matcher(GPUOnly(), checks=["constant_shift"])[0]
    assert "needs_gpu=True" in r.reason and "torch.cuda.is_available() is False" in r.reason


def test_kit_imports_without_pytest_and_hypothesis() -> None:
    code = (
        "import sys; sys.modules['pytest'] = None; sys.modules['hypothesis'] = None\n"
        "import vpp4dc, vpp4dc.matching.registry, vpp4dc.completion.pipeline\n"
        "assert 'vpp4dc.testing' not in sys.modules\n"
        "import vpp4dc.testing, vpp4dc.testing.cli\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"


# --------------------------------------------------------------------------- pytest integration


@parametrize_with_checks(["sgm", vpp4dc_opencv.BMMatcher(**FAST)], options={"sgm": FAST})
def test_parametrized_conformance(matcher, check) -> None:
    check(matcher)


def test_parametrize_with_checks_ids() -> None:
    mark = parametrize_with_checks(["sgm", vpp4dc_opencv.BMMatcher(**FAST)], options={"sgm": FAST})
    ids = [p.id for p in mark.args[1]]
    assert ids == [f"sgm-{c}" for c in ALL] + [f"bm-{c}" for c in ALL]
    assert mark.args[0] == ("matcher", "check")


def test_pytest_plugin(tmp_path) -> None:
    (tmp_path / "test_fixture.py").write_text(
        "def test_fx(matcher_check):\n"
        "    res = matcher_check('sgm', options={'num_disparities': 32})\n"
        "    assert {r.status for r in res} == {'pass', 'skip'}  # skip: batch (no compute_batch)\n"
    )
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "vpp4dc.testing.pytest_plugin", "-p", "no:cacheprovider",
           "--vpp4dc-matcher", "sgm", "--vpp4dc-options", '{"num_disparities": 32}', str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{len(ALL)} passed, 1 skipped" in out.stdout  # one item per check + the fixture test; batch skips


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vpp4dc")
    add_command(parser.add_subparsers(dest="command"))
    return parser


def test_cli_passes_on_sgm() -> None:
    args = _parser().parse_args(["test-matcher", "sgm", "--options", '{"num_disparities": 32}'])
    buf = io.StringIO()
    code = args.func(args, stdout=buf)
    text = buf.getvalue()
    assert code == 0, text
    lines = text.splitlines()
    assert lines[0].split() == ["check", "status", "time", "message"]
    for c in ALL:
        row = next(line for line in lines if line.startswith(c + " "))
        assert row.split()[1] == ("skip" if c == "batch" else "pass") and row.split()[2].endswith("s")
    assert "all checks passed" in text


def test_cli_failure_exit_code_and_expected_failure(capsys: pytest.CaptureFixture) -> None:
    # min_disparity=8 cannot recover a 6 px shift: constant_shift fails
    opts = '{"num_disparities": 32, "min_disparity": 8}'
    args = _parser().parse_args(["test-matcher", "sgm", "--options", opts])
    assert args.func(args) == 1
    out = capsys.readouterr().out
    assert "constant_shift" in out and "fail" in out
    args = _parser().parse_args(
        ["test-matcher", "sgm", "--options", opts, "--expected-failure", "constant_shift=min_disparity above the shift"]
    )
    assert args.func(args) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("constant_shift"))
    assert "xfail" in row and "min_disparity above the shift" in row


# --------------------------------------------------------------------------- strategies

hypothesis = pytest.importorskip("hypothesis")


def test_strategies_draw_valid_inputs() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.testing.strategies import patterns, rigs, sparse_depths, stereo_pairs

    sgm = vpp4dc_opencv.SGMMatcher(**FAST)

    @settings(max_examples=10, deadline=None)
    @given(stereo_pairs(divisor=4, max_side=40))
    def pairs(pair) -> None:
        left, right, d = pair
        assert left.dtype == np.float32 and left.shape == right.shape
        assert left.shape[0] % 4 == 0 and left.shape[1] % 4 == 0
        if d < left.shape[1]:
            np.testing.assert_array_equal(right[:, : left.shape[1] - d], left[:, d:])
        assert sgm.compute(left, right).shape == left.shape[:2]

    @settings(max_examples=10, deadline=None)
    @given(st.data())
    def pipelines(data) -> None:
        depth = data.draw(sparse_depths(shape=(24, 32), density=(0.02, 0.2)))
        rig = data.draw(rigs(width=32, height=24))
        pattern = data.draw(patterns())
        assert depth.dtype == np.float32 and (depth >= 0).all()
        if (depth > 0).any():
            pair = Pipeline(rig=rig, matcher=sgm, pattern=pattern).project(None, depth)
            assert pair.left.shape == pair.right.shape

    pairs()
    pipelines()


class FixedSize(_Base):
    """Accepts only 64x96 inputs (like a static-shape exported model) and says so."""

    @property
    def info(self) -> MatcherInfo:
        return attrs.evolve(super().info, fixed_size=(64, 96))

    def compute(self, left, right, *, context=None, hints=None):
        if left.shape[:2] != (64, 96):
            raise ValueError(f"fixed-size model got {left.shape[:2]}")
        return super().compute(left, right, context=context)


def test_fixed_size_matchers_are_checked_at_their_size_and_skip_odd_sizes() -> None:
    results = check_matcher(FixedSize(), on_fail="return")
    st = _statuses(results)
    assert st["odd_sizes"] == "skip" and "fixed_size=(64, 96)" in {r.check: r for r in results}["odd_sizes"].message
    assert not _failed(results), _failed(results)


def test_pipeline_refuses_a_frame_that_does_not_fit_a_fixed_size_matcher() -> None:
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.errors import InputError
    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.rig import VirtualRig

    depth = np.zeros((40, 50), np.float32)
    depth[20, 30] = 3.0
    pipe = Pipeline(rig=VirtualRig(Intrinsics(50, 50, 25, 20), 0.1), matcher=FixedSize())
    with pytest.raises(InputError, match=r"only accepts inputs of size \(64, 96\)"):
        pipe.complete(None, depth)


# --------------------------------------------------------------------------- signature and batch


class OldSignature(_Base):
    """Written for the protocol before ``hints=`` joined it."""

    def compute(self, left, right, *, context=None):  # type: ignore[override]
        return super().compute(left, right)


class KwargsSignature(_Base):
    def compute(self, left, right, **kwargs):  # type: ignore[override]
        return super().compute(left, right)


class Batched(_Base):
    """compute_batch = compute per frame, as the protocol asks."""

    def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
        return [self.compute(a, b) for a, b in zip(lefts, rights)]


class BatchDisagrees(Batched):
    def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
        return [out + np.float32(0.5) for out in super().compute_batch(lefts, rights)]


class BatchTooShort(Batched):
    def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
        return super().compute_batch(lefts, rights)[:-1]


class BatchWithoutHints(Batched):
    def compute_batch(self, lefts, rights, contexts=None):  # type: ignore[override]
        return super().compute_batch(lefts, rights)


def test_signature_check_requires_context_and_hints_keywords() -> None:
    (r,) = check_matcher(OldSignature(), on_fail="return", checks=["signature"])
    assert r.status == "fail" and "hints=" in r.message and "compute(left, right, *, context=None, hints=None)" in r.message
    (r,) = check_matcher(KwargsSignature(), on_fail="return", checks=["signature"])
    assert r.status == "pass"
    (r,) = check_matcher(BatchWithoutHints(), on_fail="return", checks=["signature"])
    assert r.status == "fail" and "compute_batch" in r.message and "hints=" in r.message


def test_batch_check_passes_an_honest_batch_matcher_and_catches_liars() -> None:
    assert _statuses(check_matcher(Batched(), on_fail="return", checks=["batch"])) == {"batch": "pass"}
    (r,) = check_matcher(BatchDisagrees(), on_fail="return", checks=["batch"])
    assert r.status == "fail" and "differs from compute" in r.message and "0.5" in r.message
    (r,) = check_matcher(BatchTooShort(), on_fail="return", checks=["batch"])
    assert r.status == "fail" and "returned 2 maps for 3 pairs" in r.message
    (r,) = check_matcher(_Base(), on_fail="return", checks=["batch"])
    assert r.status == "skip" and "no compute_batch" in r.message
