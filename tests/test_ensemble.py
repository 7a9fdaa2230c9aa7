"""Test-time ensembles (issue 20): ``Pipeline(ensemble=N)``, ``--ensemble N``, method JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vpp4dc.cli import main
from vpp4dc.completion.ensemble import Ensemble, as_ensemble, fuse_median
from vpp4dc.completion.methods import MethodSpec, build_method
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.errors import InputError, PluginError
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.projection.pattern import RandomPattern

K = Intrinsics(fx=200.0, fy=200.0, cx=31.5, cy=23.5)
RIG = VirtualRig(K, baseline=0.2)  # b f = 40 m px: 4 m is 10 px


class OffsetBatchMatcher:
    """Returns the true disparity of a 4 m wall plus ``offsets[k]`` for the k-th pair it sees."""

    def __init__(self, offsets, nan_members=()):
        self.info = MatcherInfo(name="offset-batch")
        self.offsets = list(offsets)
        self.nan_members = set(nan_members)
        self.batches: list[list[np.ndarray]] = []
        self.seen = 0

    def _one(self, left):
        k = self.seen
        self.seen += 1
        value = np.nan if k in self.nan_members else 10.0 + self.offsets[k % len(self.offsets)]
        return np.full(left.shape[:2], value, np.float32)

    def compute(self, left, right, *, context=None, hints=None):
        return self._one(left)

    def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
        self.batches.append([np.array(x) for x in lefts])
        return [self._one(x) for x in lefts]


def _wall(h=48, w=64, hints=300, seed=0):
    g = np.random.default_rng(seed)
    sparse = np.zeros((h, w), np.float32)
    sparse.flat[g.choice(h * w, hints, replace=False)] = 4.0
    image = g.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return image, sparse


def test_fuse_median_takes_the_median_over_the_members_with_an_estimate():
    a = np.array([[1.0, np.nan, np.nan], [2.0, 5.0, np.inf]])
    b = np.array([[3.0, np.nan, 7.0], [2.0, 9.0, np.nan]])
    c = np.array([[2.0, np.nan, np.nan], [2.0, 6.0, np.nan]])
    depth, spread, count = fuse_median([a, b, c])
    np.testing.assert_array_equal(count, [[3, 0, 1], [3, 3, 0]])
    np.testing.assert_allclose(depth, [[2.0, np.nan, 7.0], [2.0, 6.0, np.nan]])
    np.testing.assert_allclose(spread, [[1.0, np.nan, 0.0], [0.0, 1.0, np.nan]])
    assert depth.dtype == spread.dtype == np.float32


def test_fuse_median_refuses_no_maps_or_mixed_shapes():
    with pytest.raises(InputError, match="no depth map"):
        fuse_median([])
    with pytest.raises(InputError, match="one shape"):
        fuse_median([np.zeros((2, 2)), np.zeros((2, 3))])


def test_ensemble_matches_every_member_in_one_batch_and_fuses_by_the_median():
    image, sparse = _wall()
    matcher = OffsetBatchMatcher([0.0, 2.0, -1.0])  # 4 m, 3.33 m, 4.44 m
    out = Pipeline(rig=RIG, matcher=matcher, ensemble=3).complete(image, sparse)
    assert len(matcher.batches) == 1 and len(matcher.batches[0]) == 3
    first, second, third = matcher.batches[0]
    assert not np.array_equal(first, second) and not np.array_equal(second, third)  # three pattern seeds
    np.testing.assert_allclose(out.depth, 4.0, rtol=1e-5)
    assert out.valid.all()
    assert out.ensemble is not None and out.ensemble.members == 3
    np.testing.assert_allclose(out.ensemble.spread, 40 / 9 - 4, rtol=1e-4)  # MAD of (0, 0.667, 0.444) m
    assert out.ensemble.spread.shape == sparse.shape and out.ensemble.spread.dtype == np.float32
    np.testing.assert_array_equal(out.ensemble.count, 3)


def test_member_zero_is_the_single_run():
    image, sparse = _wall()
    single = Pipeline(rig=RIG, matcher="sgm", seed=3).complete(image, sparse)
    assert Pipeline(rig=RIG, matcher="sgm", seed=3, ensemble=1).ensemble is None
    members = Ensemble(size=3).member_pipelines(Pipeline(rig=RIG, matcher="sgm", seed=3))
    assert [m.seed for m in members] == [3, 4, 5] and all(m.ensemble is None for m in members)
    np.testing.assert_array_equal(members[0].complete(image, sparse).depth, single.depth)


def test_a_member_without_usable_estimate_is_left_out():
    image, sparse = _wall()
    out = Pipeline(rig=RIG, matcher=OffsetBatchMatcher([0.0, 3.0, 1.0], nan_members={1}), ensemble=3).complete(
        image, sparse)
    assert out.ensemble.members == 2
    np.testing.assert_allclose(out.depth, (4.0 + 40 / 11) / 2, rtol=1e-4)  # median of 4 m and 3.64 m
    with pytest.raises(PluginError, match="no usable disparity"):
        Pipeline(rig=RIG, matcher=OffsetBatchMatcher([0.0], nan_members={0, 1}), ensemble=2).complete(image, sparse)


def test_patch_sizes_and_baselines_vary_the_members():
    pipe = Pipeline(rig=RIG, matcher="sgm", pattern=RandomPattern(patch_size=5),
                    ensemble={"size": 4, "patch_sizes": [3, 5], "baselines": [1.0, 0.5]})
    members = pipe.ensemble.member_pipelines(pipe)
    assert [m.pattern.patch_size for m in members] == [3, 5, 3, 5]
    assert [m.rig.baseline for m in members] == pytest.approx([0.2, 0.1, 0.2, 0.1])
    image, sparse = _wall()
    out = pipe.complete(image, sparse)
    assert out.ensemble.members == 4 and np.isfinite(out.depth).all()


def test_ensemble_through_complete_batch_equals_complete():
    image, sparse = _wall()
    image2, sparse2 = _wall(seed=1)
    pipe = Pipeline(rig=RIG, matcher="sgm", ensemble=2)
    outs = pipe.complete_batch([(image, sparse), (image2, sparse2)])
    np.testing.assert_array_equal(outs[1].depth, pipe.complete(image2, sparse2).depth)
    assert all(o.ensemble.members == 2 for o in outs)


@pytest.mark.parametrize("value, message", [
    (0, "1..64"), (65, "1..64"), (True, "member count"), ("4", "member count"), (2.5, "member count"),
    ({"size": 2, "seeds": [1]}, "unknown keys"), ({"size": 2, "patch_sizes": "35"}, "list"),
    ({"size": 2, "patch_sizes": [4]}, "patch_sizes"), ({"size": 2, "patch_sizes": [3.0]}, "patch_sizes"),
    ({"size": 2, "baselines": [0.0]}, "0.1..10"), ({"size": 2, "baselines": [float("nan")]}, "0.1..10"),
])
def test_bad_ensembles_are_input_errors(value, message):
    with pytest.raises(InputError, match=message):
        as_ensemble(value)
    with pytest.raises(InputError, match=message):
        Pipeline(rig=RIG, matcher="sgm", ensemble=value)


def test_patch_sizes_need_a_pattern_with_a_patch_size():
    class Plain:
        needs_image = False

    pipe = Pipeline(rig=RIG, matcher="sgm", ensemble={"size": 2, "patch_sizes": [3]})
    with pytest.raises(InputError, match="no patch_size"):
        Ensemble(size=2, patch_sizes=(3,)).member_pipelines(type("P", (), {"pattern": Plain(), "seed": 0})())
    assert pipe.ensemble.patch_sizes == (3,)


def test_method_json_carries_the_ensemble_and_old_records_still_match():
    spec = MethodSpec.parse('{"matcher": "sgm", "ensemble": 4}')
    assert spec.ensemble == 4 and spec.label == "vpp-sgm-random-ens4"
    assert build_method(spec).pipeline(K, 0.2).ensemble == Ensemble(size=4)
    single = MethodSpec.parse("vpp:sgm:random")
    assert "ensemble" not in single.as_json()  # the spec records of runs made before ensembles
    assert MethodSpec.parse('{"matcher": "sgm", "ensemble": 1}').as_json() == single.as_json()
    with pytest.raises(InputError, match="VPP methods"):
        MethodSpec.parse('{"name": "nearest", "kind": "baseline", "ensemble": 2}')
    with pytest.raises(InputError, match="1..64"):
        MethodSpec.parse('{"matcher": "sgm", "ensemble": -1}')


@pytest.fixture
def frame_files(plane_frame):
    return ["complete", "--image", str(plane_frame["image"]), "--sparse", str(plane_frame["sparse"]), "--intrinsics",
            "200,200,80,48", "--baseline", "0.2", "--matcher", "sgm", "--matcher-options", '{"num_disparities": 64}']


def test_complete_ensemble_flag(frame_files, tmp_path, capsys, plane_scene):
    assert main(frame_files + ["--ensemble", "3", "-o", str(tmp_path / "e")]) == 0
    json.loads(capsys.readouterr().out)
    depth = np.load(tmp_path / "e" / "frame_depth.npy")
    assert np.median(np.abs(depth - plane_scene["depth"]) / plane_scene["depth"]) < 0.03
    assert main(frame_files + ["--ensemble", "0", "-o", str(tmp_path / "f")]) == 1
    assert "ensemble" in capsys.readouterr().err
    assert not (tmp_path / "f" / "frame_depth.npy").exists()
