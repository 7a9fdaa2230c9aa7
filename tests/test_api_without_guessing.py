"""Issue 22, "API without guessing": names for the pipeline's parts, option errors that list the
valid options, intrinsics files, metrics on non-hint pixels, batches with per-frame intrinsics,
folder runs of a composed pipeline."""

from __future__ import annotations

import pickle
from pathlib import Path

import attrs
import numpy as np
import pytest

from vpp4dc import (
    DataFileError,
    InputError,
    Intrinsics,
    MatcherInfo,
    Pipeline,
    UnknownNameError,
    UnknownOptionError,
    VirtualRig,
    create_baseline,
    create_matcher,
    create_pattern,
    depth_metrics,
    read_intrinsics,
    write_intrinsics,
)
from vpp4dc.datasets import read_intrinsics_file
from vpp4dc.datasets.hint_sampling import sample_random_hints
from vpp4dc.evaluation.metrics import disparity_metrics
from vpp4dc.projection.pattern import AdaptivePattern

F = 200.0


def rig(w: int = 160, h: int = 96, k: Intrinsics | None = None) -> VirtualRig:
    return VirtualRig(k or Intrinsics(F, F, w / 2, h / 2), baseline=0.1)


def frame(plane_scene, seed: int = 0, shift: int = 0):
    sparse, _ = sample_random_hints(plane_scene["depth"], count=40, seed=seed)
    return np.roll(plane_scene["image"], shift, axis=1), sparse


# --------------------------------------------------------------------------- names for parts


def test_pipeline_takes_registered_names_for_matcher_and_pattern(plane_scene):
    image, sparse = frame(plane_scene)
    by_name = Pipeline(rig=rig(), matcher="sgm", pattern="adaptive")
    assert by_name.matcher.info.name == "sgm" and isinstance(by_name.pattern, AdaptivePattern)
    by_object = Pipeline(rig=rig(), matcher=create_matcher("sgm"), pattern=create_pattern("adaptive"))
    np.testing.assert_array_equal(by_name.complete(image, sparse).depth, by_object.complete(image, sparse).depth)
    assert attrs.evolve(by_name, matcher="bm").matcher.info.name == "bm"  # evolve takes names too


@pytest.mark.parametrize("field,name", [("matcher", "sgmm"), ("pattern", "adaptve")])
def test_an_unknown_part_name_lists_the_installed_ones(field, name):
    options = {"matcher": "sgm", field: name}
    with pytest.raises(UnknownNameError, match=rf"no {field} named '{name}' is installed \(installed: .*"
                                               rf"{'sgm' if field == 'matcher' else 'adaptive'}"):
        Pipeline(rig=rig(), **options)


def test_a_wrong_type_of_part_still_names_the_argument():
    with pytest.raises(InputError, match="matcher: int is not a StereoMatcher"):
        Pipeline(rig=rig(), matcher=3)
    with pytest.raises(InputError, match=r"pattern: expected a Pattern \(e.g. RandomPattern\(\) or \"random\"\)"):
        Pipeline(rig=rig(), matcher="sgm", pattern=3)


# --------------------------------------------------------------------------- unknown options


@pytest.mark.parametrize(
    "build,listed",
    [
        (lambda: create_matcher("sgm", num_disp=64), r"unknown option 'num_disp' \(did you mean 'num_disparities'\?\); "
                                                      r"valid options: .*block_size.*num_disparities"),
        (lambda: create_matcher("bm", blocksize=5), r"unknown option 'blocksize' \(did you mean 'block_size'\?\)"),
        (lambda: create_pattern("random", size=3), r"pattern 'random' .*unknown option 'size'; valid options: "
                                                   r"colour, patch_size, uniform"),
        # a factory forwarding **options: the valid ones are read from the class it builds
        (lambda: create_pattern("adaptive", patchsize=3), r"unknown option 'patchsize' \(did you mean 'patch_size'\?\)"
                                                          r"; valid options: .*sigma_xy.*values_from"),
        (lambda: create_baseline("nearest", radius=2), r"baseline 'nearest' .*unknown option 'radius'"),
        (lambda: create_matcher("sgm", num_disp=64, blok=3), r"unknown options 'blok', 'num_disp'"),
    ],
    ids=["sgm", "bm", "random", "adaptive-forwarded", "baseline", "two"],
)
def test_an_unknown_option_lists_the_valid_ones(build, listed):
    with pytest.raises(UnknownOptionError, match=listed) as info:
        build()
    assert isinstance(info.value, TypeError) and isinstance(info.value, InputError)


def test_a_plugin_factory_forwarding_options_lists_its_class_options():
    pytest.importorskip("vpp4dc_onnx")
    with pytest.raises(UnknownOptionError, match=r"matcher 'onnx' .*unknown option 'modle' \(did you mean 'model'\?\)"):
        create_matcher("onnx", modle="vpp-synth")


# --------------------------------------------------------------------------- intrinsics files


@pytest.mark.parametrize("one_line", [False, True])
def test_intrinsics_round_trip_in_both_documented_layouts(tmp_path, one_line):
    k = Intrinsics(721.5377, 721.5377, 609.5593, 172.854)
    path = write_intrinsics(tmp_path / "K.txt", k, one_line=one_line)
    assert len(path.read_text().strip().splitlines()) == (1 if one_line else 3)
    assert read_intrinsics(path) == k
    assert read_intrinsics_file(path) == k  # the dataset readers' name: the same reader


def test_read_intrinsics_accepts_kitti_one_line_and_four_numbers(tmp_path):
    p = tmp_path / "intrinsics.txt"
    p.write_text("721.5 0 609.6 0 721.5 172.9 0 0 1\n")  # np.loadtxt gives shape (9,) here
    assert read_intrinsics(p) == Intrinsics(721.5, 721.5, 609.6, 172.9)
    p.write_text("500, 501, 320, 240")
    assert read_intrinsics(p) == Intrinsics(500, 501, 320, 240)


@pytest.mark.parametrize(
    "text,problem",
    [
        ("1 2 3", r"found 3 number\(s\)"),
        ("721 0 600 0 721 170 0 0 1 5", r"found 10 number\(s\)"),
        ("fx=721 fy=721", r"intrinsics must be numbers, found 'fx=721'"),
        ("nan 0 1 0 1 1 0 0 1", "holds NaN or inf"),
        ("721 3 600 0 721 170 0 0 1", r"bad intrinsics \(K: skew"),
        ("-5 0 600 0 721 170 0 0 1", r"bad intrinsics \(fx: focal length"),
    ],
)
def test_read_intrinsics_refuses_bad_files_naming_the_file(tmp_path, text, problem):
    p = tmp_path / "K.txt"
    p.write_text(text)
    with pytest.raises(DataFileError, match=rf"K.txt: .*{problem}"):
        read_intrinsics(p)


def test_read_intrinsics_binary_and_write_intrinsics_wrong_type(tmp_path):
    p = tmp_path / "K.txt"
    p.write_bytes(b"\x89PNG\xff\xfe\x00")
    with pytest.raises(DataFileError, match="cannot be read as text"):
        read_intrinsics(p)
    with pytest.raises(InputError, match=r"expected an Intrinsics\(fx, fy, cx, cy\), got ndarray"):
        write_intrinsics(tmp_path / "out.txt", np.eye(3))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- metrics on non-hint pixels


def test_metrics_exclude_the_hints():
    gt = np.full((20, 30), 4.0, np.float32)
    sparse = np.zeros_like(gt)
    sparse[::4, ::5] = 4.0
    pred = np.where(sparse > 0, 4.0, 5.0).astype(np.float32)  # exact at the hints, 1 m off elsewhere
    everything = depth_metrics(pred, gt)
    non_hint = depth_metrics(pred, gt, exclude=sparse > 0)
    assert everything.mae < 1.0 and non_hint.mae == pytest.approx(1.0)
    assert non_hint.n == gt.size - int((sparse > 0).sum())
    assert non_hint == depth_metrics(pred, gt, mask=sparse == 0)
    both = depth_metrics(pred, gt, mask=np.arange(30)[None, :].repeat(20, 0) < 15, exclude=sparse > 0)
    assert both.n == 15 * 20 - int((sparse[:, :15] > 0).sum())
    assert disparity_metrics(pred, gt, exclude=sparse > 0).epe == pytest.approx(1.0)


def test_metrics_exclude_errors_name_the_fix():
    gt = np.ones((4, 4), np.float32)
    with pytest.raises(InputError, match=r"exclude: expected a boolean array \(e.g. exclude=sparse_depth > 0"):
        depth_metrics(gt, gt, exclude=gt)  # the sparse map itself instead of sparse > 0
    with pytest.raises(InputError, match="exclude: selects no pixel with valid gt"):
        depth_metrics(gt, gt, exclude=np.ones((4, 4), bool))
    with pytest.raises(InputError, match=r"exclude has shape \(2, 2\) but gt has shape \(4, 4\)"):
        depth_metrics(gt, gt, exclude=np.ones((2, 2), bool))


# --------------------------------------------------------------------------- batches


class Batcher:
    """A batch matcher whose disparity depends on the frame, counting its calls."""

    def __init__(self) -> None:
        self.info = MatcherInfo(name="batcher", max_disparity=100, divisor=32)
        self.batches: list[int] = []
        self.singles = 0

    def compute(self, left, right, *, context=None, hints=None):
        self.singles += 1
        return np.full(left.shape[:2], 1.0 + float(left.mean()) / 20.0, dtype=np.float32)

    def compute_batch(self, lefts, rights, *, contexts=None, hints=None):
        self.batches.append(len(lefts))
        return [np.full(a.shape[:2], 1.0 + float(a.mean()) / 20.0, dtype=np.float32) for a in lefts]


def test_complete_batch_with_per_frame_intrinsics_uses_one_batch_call(plane_scene):
    (i1, s1), (i2, s2) = frame(plane_scene, 0), frame(plane_scene, 1, shift=9)
    k2 = Intrinsics(2 * F, 2 * F, 70, 40)  # another camera: twice the focal, so half the depth per px
    m = Batcher()
    pipe = Pipeline(rig=rig(), matcher=m)
    outs = pipe.complete_batch([(i1, s1), (i2, s2, k2)])
    assert m.batches == [2] and m.singles == 0
    np.testing.assert_array_equal(outs[0].depth, pipe.complete(i1, s1).depth)
    alone = Pipeline(rig=rig(k=k2), matcher=Batcher()).complete(i2, s2)
    np.testing.assert_array_equal(outs[1].depth, alone.depth)
    np.testing.assert_array_equal(outs[1].depth, pipe.complete(i2, s2, intrinsics=k2).depth)
    # the same disparity means twice the depth with twice the focal: the frame's own camera was used
    assert not np.array_equal(outs[1].depth, pipe.complete(i2, s2).depth)


def test_complete_batch_takes_samples_and_keeps_the_two_list_form(plane_scene):
    @attrs.frozen
    class Sample:
        image: np.ndarray
        sparse_depth: np.ndarray
        intrinsics: Intrinsics

    (i1, s1), (i2, s2) = frame(plane_scene, 0), frame(plane_scene, 1, shift=9)
    pipe = Pipeline(rig=rig(), matcher=Batcher())
    samples = [Sample(i1, s1, pipe.rig.intrinsics), Sample(i2, s2, Intrinsics(F, F, 60, 50))]
    outs = pipe.complete_batch(samples)
    np.testing.assert_array_equal(outs[1].depth, pipe.complete(i2, s2, Intrinsics(F, F, 60, 50)).depth)
    legacy = pipe.complete_batch([i1, i2], [s1, s2])
    np.testing.assert_array_equal(legacy[0].depth, outs[0].depth)
    assert pipe.complete_batch([]) == []


@pytest.mark.parametrize(
    "frames,problem",
    [
        (np.zeros((2, 4, 4)), "frames must be a list of"),
        ([np.zeros((4, 4))], r"frame 0 must be \(image, sparse_depth\), .* got ndarray \(for two lists"),
        ([("a",)], "frame 0 must be .* got a tuple of 1"),
    ],
)
def test_complete_batch_refuses_what_is_no_frame(frames, problem):
    with pytest.raises(InputError, match=problem):
        Pipeline(rig=rig(), matcher=Batcher()).complete_batch(frames)


def test_complete_refuses_intrinsics_of_the_wrong_type(plane_scene):
    image, sparse = frame(plane_scene)
    with pytest.raises(InputError, match=r"intrinsics: expected None or an Intrinsics.*read_intrinsics"):
        Pipeline(rig=rig(), matcher="sgm").complete(image, sparse, intrinsics=np.eye(3))


# --------------------------------------------------------------------------- folder runs of a pipeline


def test_complete_folder_takes_a_composed_pipeline(plane_scene, tmp_path):
    from vpp4dc.runs.folder import complete_folder

    @attrs.frozen
    class Item:
        name: str
        image: np.ndarray
        sparse_depth: np.ndarray
        intrinsics: Intrinsics

    (i1, s1), (i2, s2) = frame(plane_scene, 0), frame(plane_scene, 1, shift=9)
    k2 = Intrinsics(F, F, 60, 50)
    pipe = Pipeline(rig=rig(), matcher="sgm", pattern="adaptive")
    items = [Item("a", i1, s1, pipe.rig.intrinsics), Item("b", i2, s2, k2)]
    out = tmp_path / "out"
    summary = complete_folder(items, pipe, out, progress=False)
    assert summary.computed == 2 and not summary.failures
    np.testing.assert_array_equal(np.load(out / "b_depth.npy"), pipe.complete(i2, s2, k2).depth)
    assert complete_folder(items, pipe, out, progress=False).skipped == 2  # resumed
    with pytest.raises(InputError, match=r"another method .*method.seed: 0 -> 4"):
        complete_folder(items, attrs.evolve(pipe, seed=4), out, progress=False)


def test_complete_folder_refuses_a_pipeline_that_cannot_reach_process_workers(tmp_path):
    from vpp4dc.runs.folder import complete_folder

    m = Batcher()
    m.hook = lambda: None  # type: ignore[attr-defined]  # lambdas do not pickle
    pipe = Pipeline(rig=rig(), matcher=m)
    with pytest.raises((pickle.PicklingError, AttributeError)):
        pickle.dumps(pipe)
    with pytest.raises(InputError, match=r"cannot be sent to 'processes' workers .*executor='local'"):
        complete_folder([], pipe, tmp_path / "o", executor="processes", progress=False)
    with pytest.raises(InputError, match="method must be a MethodSpec or a Pipeline, got str"):
        complete_folder([], "vpp:sgm", tmp_path / "o", progress=False)  # type: ignore[arg-type]
