"""``vpp4dc train``: a tiny run learns, a resumed run is the straight run bit for bit, the outputs load."""

from __future__ import annotations

import csv
import json
import os
import sys

import attrs
import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc_torch.common import load_state_dict  # noqa: E402
from vpp4dc_torch.raft_stereo import RAFTStereo, RAFTStereoMatcher  # noqa: E402
from vpp4dc_torch.train import TrainConfig, VPPTrainingSet, make_sources, sequence_loss, train  # noqa: E402

from vpp4dc.training.augmentation import VPPAugmentation  # noqa: E402
from vpp4dc.cli import main  # noqa: E402
from vpp4dc.errors import InputError  # noqa: E402
from vpp4dc.io import read_image  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


def _quiet(line: str) -> None:
    pass


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_tiny_run_loss_decreases_and_exports_loadable_weights(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "safetensors.torch", None)  # the .pt fallback (safetensors: below)
    cfg = TrainConfig(config="tiny", steps=30, batch_size=2, crop=(64, 96), iters=3, val_iters=3, lr=1e-3,
                      seed=0, val_every=30, val_samples=4, checkpoint_every=10)
    summary = train(cfg, tmp_path / "run", log=_quiet)
    run = tmp_path / "run"
    rows = _rows(run / "losses.csv")
    assert [int(r["step"]) for r in rows] == list(range(1, 31))
    loss = np.array([float(r["loss"]) for r in rows])
    assert np.isfinite(loss).all()
    first, last = loss[:6].mean(), loss[-6:].mean()
    assert last < 0.8 * first, f"loss did not fall: first 6 steps {first:.3f}, last 6 {last:.3f}"
    val = _rows(run / "val.csv")
    assert [int(r["step"]) for r in val] == [0, 30]
    assert float(val[1]["epe"]) < float(val[0]["epe"])
    png = read_image(run / "losses.png")
    assert png.shape == (500, 900, 3) and png.min() < 255
    assert json.loads((run / "config.json").read_text())["config"] == "tiny"
    assert [p.name for p in sorted((run / "checkpoints").iterdir())] == ["step_000010.pt", "step_000020.pt",
                                                                         "step_000030.pt"]
    # the export: float16 .pt state dict, read by the matchers' loader and runnable as a matcher
    assert summary["weights"].endswith("model.pt")
    state = load_state_dict(run / "model.pt", network="raft-stereo", where="-")
    assert all(v.dtype == torch.float16 for v in state.values() if v.is_floating_point())
    model_json = json.loads((run / "model.json").read_text())
    matcher = RAFTStereoMatcher(weights=str(run / "model.pt"), **{k: v for k, v in model_json["options"].items()
                                                                  if k != "init_from_hints"})
    g = np.random.default_rng(0)
    img = g.uniform(0, 255, (40, 50, 3)).astype(np.float32)
    out = matcher.compute(img, img, context=img)
    assert out.shape == (40, 50) and out.dtype == np.float32


def _final_state(run):
    ckpt = sorted((run / "checkpoints").glob("step_*.pt"))[-1]
    return torch.load(ckpt, weights_only=True)


def test_resume_continues_bit_for_bit(tmp_path):
    cfg = TrainConfig(config="tiny", steps=6, batch_size=2, crop=(64, 64), iters=2, lr=1e-3, seed=3,
                      checkpoint_every=3, keep=0)
    train(cfg, tmp_path / "straight", log=_quiet)
    half = train(cfg, tmp_path / "split", stop_after=3, log=_quiet)
    assert half["step"] == 3 and "weights" not in half
    assert [p.name for p in (tmp_path / "split" / "checkpoints").iterdir()] == ["step_000003.pt"]
    with pytest.raises(InputError, match="--resume"):
        train(cfg, tmp_path / "split", log=_quiet)
    done = train(cfg, tmp_path / "split", resume=True, log=_quiet)
    assert done["step"] == 6 and "weights" in done
    a, b = _final_state(tmp_path / "straight"), _final_state(tmp_path / "split")
    assert a["step"] == b["step"] == 6
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    for pid, s in a["optimizer"]["state"].items():
        for name in ("exp_avg", "exp_avg_sq"):
            assert torch.equal(s[name], b["optimizer"]["state"][pid][name])
    assert a["scheduler"] == b["scheduler"]
    straight, split = _rows(tmp_path / "straight" / "losses.csv"), _rows(tmp_path / "split" / "losses.csv")
    assert [r["loss"] for r in straight] == [r["loss"] for r in split] and len(split) == 6


def test_safetensors_export(tmp_path):
    pytest.importorskip("safetensors", reason="needs safetensors (a vpp4dc-torch dependency)")
    cfg = TrainConfig(config="tiny", steps=1, batch_size=1, crop=(32, 64), iters=1, seed=0)
    summary = train(cfg, tmp_path / "run", log=_quiet)
    assert summary["weights"].endswith("model.safetensors")
    state = load_state_dict(summary["weights"], network="raft-stereo", where="-")
    model = RAFTStereo("tiny")
    assert set(state) == set(model.state_dict())


def test_init_disparity_starts_the_refinement_there():
    torch.manual_seed(0)
    model = RAFTStereo("tiny").eval()
    with torch.no_grad():  # no update: the flow stays at its initial value
        model.update_block.flow_head.conv2.weight.zero_()
        model.update_block.flow_head.conv2.bias.zero_()
    x = torch.rand(1, 3, 32, 64)
    init = torch.full((1, 1, 32, 64), 6.0)
    preds: list[torch.Tensor] = []
    with torch.no_grad():
        low, up = model(x, x, iters=3, context=x, init_disparity=init, predictions=preds)
        _, zero = model(x, x, iters=3, context=x)
    assert torch.allclose(low[:, 0], torch.full_like(low[:, 0], -6.0 / 4)) and (low[:, 1] == 0).all()
    inner = up[..., 4:-4, 4:-4]  # (the convex upsampling pads with zeros at the border, as the official code)
    assert torch.allclose(inner, torch.full_like(inner, -6.0), atol=1e-5)
    assert len(preds) == 3 and torch.equal(preds[-1], up)
    assert torch.allclose(zero, torch.zeros_like(zero))
    with pytest.raises(InputError, match="init_disparity"):
        model(x, x, iters=1, context=x, init_disparity=torch.zeros(1, 1, 16, 16))


def test_zero_init_head_starts_design_2_at_the_interpolated_hints():
    from vpp4dc_torch.raft_stereo import prepare_images
    from vpp4dc_torch.train import build_model

    cfg = TrainConfig(config="tiny", crop=(32, 64), iters=3, init_from_hints=True, zero_init_head=True)
    model = build_model(cfg, torch.device("cpu")).eval()
    g = torch.Generator().manual_seed(0)
    init = torch.rand(1, 1, 32, 64, generator=g) * 10 + 1
    pooled = torch.nn.functional.avg_pool2d(init, 4)
    for _ in range(2):  # whatever the images, the untrained network stays at the hints (at 1/4 resolution)
        left, right, ctx = (prepare_images(torch.rand(1, 3, 32, 64, generator=g) * 255, normalize=True)
                            for _ in range(3))
        with torch.no_grad():
            low, up = model(left, right, iters=3, context=ctx, init_disparity=init)
        assert torch.allclose(-low[:, :1] * 4, pooled, atol=1e-5)
    plain = build_model(TrainConfig(config="tiny", crop=(32, 64), init_from_hints=True), torch.device("cpu"))
    with torch.no_grad():
        low, _ = plain(left, right, iters=3, context=ctx, init_disparity=init)
    assert not torch.allclose(-low[:, :1] * 4, pooled, atol=1e-3)


def test_sequence_loss_weights_iterations():
    gt = torch.full((1, 1, 2, 2), 4.0)
    valid = torch.tensor([[[[True, True], [True, False]]]])
    preds = [torch.full((1, 1, 2, 2), -2.0), torch.full((1, 1, 2, 2), -3.0)]  # flows: disparity 2, then 3
    expect = 0.5 * 2.0 + 1.0 * 1.0
    assert float(sequence_loss(preds, gt, valid, gamma=0.5)) == pytest.approx(expect)


def test_samples_depend_only_on_their_index():
    src, _, _ = make_sources("procedural", (32, 64))
    aug = VPPAugmentation(crop=(32, 64))
    a = VPPTrainingSet(src, aug, seed=1, stream=0, length=4)
    b = VPPTrainingSet(src, aug, seed=1, stream=0, length=2, offset=2)
    for k in ("left", "right", "context", "init", "disparity", "valid"):
        assert torch.equal(a[3][k], b[1][k])
    assert a[0]["left"].shape == (3, 32, 64) and a[0]["init"].shape == (1, 32, 64)
    assert not torch.equal(a[0]["left"], a[1]["left"])


def test_scene_cache_folder_trains_with_a_held_out_frame(tmp_path):
    from vpp4dc.training.synthetic import write_cache

    write_cache(tmp_path / "cache", 3, seed=0, height=48, width=80)
    train_src, val_src, what = make_sources(str(tmp_path / "cache"), (32, 64))
    assert "2 + 1 held out" in what
    cfg = TrainConfig(config="tiny", data=str(tmp_path / "cache"), steps=2, batch_size=1, crop=(32, 64), iters=1,
                      val_every=2, val_samples=1)
    summary = train(cfg, tmp_path / "run", log=_quiet)
    assert summary["step"] == 2 and np.isfinite(summary["val"]["epe"])


def test_cli(tmp_path, capsys, monkeypatch):
    import cv2

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # (--threads sets them: put back after)
        monkeypatch.delenv(var, raising=False)
    cv2_threads = cv2.getNumThreads()
    args = ["train", "--config", "tiny", "--steps", "2", "--batch-size", "1", "--crop", "32", "64", "--iters", "1",
            "--out", str(tmp_path / "run"), "--threads", "1", "--init-from-hints", "--augmentation",
            '{"density": [0.01, 0.02], "scanlines": 0.0}']
    assert main(args) == 0
    assert os.environ["OMP_NUM_THREADS"] == "1" and cv2.getNumThreads() == 1  # --threads caps every pool
    cv2.setNumThreads(cv2_threads)
    summary = json.loads(capsys.readouterr().out)
    assert summary["step"] == 2
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["init_from_hints"] is True and cfg["augmentation"]["density"] == [0.01, 0.02]
    assert main(args) == 1  # the run exists: --resume needed
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--crop", "50", "64", "--out", str(tmp_path / "x")]) == 1
    assert "multiples of 32" in capsys.readouterr().err
    assert main(["train", "--matcher", "psmnet", "--out", str(tmp_path / "y")]) == 1
    assert "at least 256 x 256" in capsys.readouterr().err  # PSMNet trains (design 3), on larger crops


def test_dataloader_workers_give_the_same_run(tmp_path):
    cfg = TrainConfig(config="tiny", steps=2, batch_size=2, crop=(32, 64), iters=1, seed=5)
    train(cfg, tmp_path / "w0", log=_quiet)
    train(cfg, tmp_path / "w2", workers=2, log=_quiet)
    a, b = _final_state(tmp_path / "w0"), _final_state(tmp_path / "w2")
    assert all(torch.equal(v, b["model"][k]) for k, v in a["model"].items())


def _plane_frame():
    g = np.random.default_rng(0)
    image = g.integers(0, 256, (40, 70, 3), dtype=np.uint8)
    sparse = np.zeros((40, 70), np.float32)
    ys, xs = g.integers(0, 40, 60), g.integers(0, 70, 60)
    sparse[ys, xs] = 5.0  # one plane at 5 m
    return image, sparse


def test_a_run_completes_depth_as_a_matcher_of_the_core_pipeline(tmp_path):
    from vpp4dc_torch.trained import matcher_from_run, run_matcher

    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.geometry.rig import VirtualRig
    from vpp4dc.projection.pattern import AdaptivePattern

    cfg = TrainConfig(config="tiny", steps=1, batch_size=1, crop=(32, 64), iters=1, seed=0, init_from_hints=True)
    train(cfg, tmp_path / "run", log=_quiet)
    image, sparse = _plane_frame()
    rig = VirtualRig(Intrinsics(fx=70.0, fy=70.0, cx=34.5, cy=19.5), baseline=0.5)
    name, weights, options = run_matcher(tmp_path / "run")
    assert name == "raft-stereo" and weights.name.startswith("model.") and options["init_from_hints"]
    assert run_matcher(tmp_path / "run", checkpoint="latest")[1].name == "step_000001.pt"
    for checkpoint in (None, "latest"):
        m = matcher_from_run(tmp_path / "run", checkpoint=checkpoint, iters=2, device="cpu")
        assert m.info.uses_hints and m.info.uses_context and m.iters == 2
        depth = Pipeline(rig=rig, matcher=m, pattern=AdaptivePattern(patch_size=5)).complete(image, sparse).depth
        assert depth.shape == (40, 70) and depth.dtype == np.float32 and np.isfinite(depth).all()
    # design 2 starts from the hints: a network that predicts no update returns them (a constant 5 m here)
    with torch.no_grad():
        m.model.update_block.flow_head.conv2.weight.zero_()
        m.model.update_block.flow_head.conv2.bias.zero_()
    depth = Pipeline(rig=rig, matcher=m, pattern=AdaptivePattern(patch_size=5)).complete(image, sparse).depth
    assert np.allclose(depth[8:-8, 8:-8], 5.0, rtol=1e-4)


def test_a_run_folder_without_what_is_asked_names_what_is_missing(tmp_path):
    from vpp4dc_torch.trained import run_matcher

    from vpp4dc.errors import MissingFileError

    with pytest.raises(MissingFileError, match="not a vpp4dc train run"):
        run_matcher(tmp_path)
    cfg = TrainConfig(config="tiny", steps=2, batch_size=1, crop=(32, 64), iters=1)
    train(cfg, tmp_path / "run", stop_after=1, log=_quiet)
    with pytest.raises(MissingFileError, match="has not finished; pass checkpoint='latest'"):
        run_matcher(tmp_path / "run")
    with pytest.raises(MissingFileError, match="no such checkpoint"):
        run_matcher(tmp_path / "run", checkpoint=tmp_path / "run" / "step_9.pt")
    name, path, options = run_matcher(tmp_path / "run", checkpoint="latest")
    assert path.name == "step_000001.pt" and options["config"] == "tiny" and not options["init_from_hints"]


def test_the_deprecated_trained_completer_is_the_pipeline(tmp_path):
    from vpp4dc_torch.trained import TrainedCompleter, matcher_from_run

    from vpp4dc.completion.pipeline import Pipeline
    from vpp4dc.geometry.camera import Intrinsics
    from vpp4dc.geometry.rig import VirtualRig
    from vpp4dc.projection.pattern import AdaptivePattern

    train(TrainConfig(config="tiny", steps=1, batch_size=1, crop=(32, 64), iters=1, init_from_hints=True),
          tmp_path / "run", log=_quiet)
    image, sparse = _plane_frame()
    k = Intrinsics(fx=70.0, fy=70.0, cx=34.5, cy=19.5)
    with pytest.warns(DeprecationWarning, match="matcher_from_run"):
        c = TrainedCompleter.from_run(tmp_path / "run", iters=2, device="cpu")
    pipe = Pipeline(rig=VirtualRig(k, baseline=0.5), matcher=matcher_from_run(tmp_path / "run", iters=2, device="cpu"),
                    pattern=AdaptivePattern(patch_size=5))
    assert np.array_equal(c.complete(image, sparse, k, baseline=0.5), pipe.complete(image, sparse).depth)


@pytest.mark.parametrize("normalize", [True, False])
def test_training_inference_and_export_prepare_the_input_alike(tmp_path, normalize):
    from vpp4dc_torch.train import run_model
    from vpp4dc_torch.trained import matcher_from_run

    cfg = TrainConfig(config="tiny", steps=1, batch_size=1, crop=(32, 64), iters=1, normalize=normalize)
    train(cfg, tmp_path / "run", log=_quiet)
    m = matcher_from_run(tmp_path / "run", iters=2, device="cpu")
    assert m.normalize is normalize and m.input_normalize is normalize
    g = torch.Generator().manual_seed(0)
    batch = {k: torch.rand(2, 3, 32, 64, generator=g) * 255 for k in ("left", "right", "context")}
    with torch.no_grad():
        trained = run_model(m.model, batch, cfg, 2)
        exported = m.export_module()(batch["left"], batch["right"], batch["context"])
    _, flow_up = m.run(batch["left"], batch["right"], batch["context"], iters=2)
    assert torch.equal(trained, -flow_up) and torch.equal(exported, -flow_up)
    other = attrs.evolve(cfg, normalize=not normalize)  # the flag matters: the other preparation differs
    with torch.no_grad():
        assert not torch.allclose(run_model(m.model, batch, other, 2), trained)


def test_frozen_modules_keep_their_warm_start_weights_and_the_rest_learns(tmp_path):
    first = TrainConfig(config="tiny", steps=2, batch_size=1, crop=(32, 64), iters=1, seed=0)
    train(first, tmp_path / "start", log=_quiet)
    start = tmp_path / "start" / "checkpoints" / "step_000002.pt"
    cfg = attrs.evolve(first, steps=3, lr=1e-3, init_weights=str(start), freeze=("fnet", "cnet"), seed=1)
    lines: list[str] = []
    train(cfg, tmp_path / "frozen", log=lines.append)
    assert any(line.startswith("freeze: ") for line in lines)
    before = torch.load(start, weights_only=True)["model"]
    after = _final_state(tmp_path / "frozen")["model"]
    params = {n for n, _ in RAFTStereo("tiny").named_parameters()}
    frozen = {k for k in params if k.split(".")[0] in ("fnet", "cnet")}
    assert frozen and params - frozen
    assert all(torch.equal(before[k], after[k]) for k in frozen)
    assert any(not torch.equal(before[k], after[k]) for k in params - frozen)
    assert json.loads((tmp_path / "frozen" / "config.json").read_text())["freeze"] == ["fnet", "cnet"]
    done = train(cfg, tmp_path / "frozen", resume=True, log=_quiet)  # the saved list reads back
    assert done["step"] == 3


def test_freeze_names_what_is_wrong(tmp_path):
    with pytest.raises(InputError, match="needs init_weights"):
        TrainConfig(config="tiny", freeze=("fnet",))
    with pytest.raises(InputError, match="module name prefixes"):
        TrainConfig(config="tiny", freeze=("fnet.",), init_weights="x.pt")
    first = TrainConfig(config="tiny", steps=1, batch_size=1, crop=(32, 64), iters=1, seed=0)
    train(first, tmp_path / "start", log=_quiet)
    cfg = attrs.evolve(first, init_weights=str(tmp_path / "start" / "checkpoints" / "step_000001.pt"),
                       freeze=("encoder",))
    with pytest.raises(InputError, match=r"'encoder' names no parameter.*fnet"):
        train(cfg, tmp_path / "bad", log=_quiet)


def test_freeze_refuses_tensors_a_partial_warm_start_leaves_random(tmp_path):
    first = TrainConfig(config="tiny", steps=1, batch_size=1, crop=(32, 64), iters=1, seed=0)
    train(first, tmp_path / "start", log=_quiet)
    start = str(tmp_path / "start" / "checkpoints" / "step_000001.pt")
    # a warm start of another width: the feature encoder's tensors do not fit, so they start fresh
    cfg = attrs.evolve(first, config="small", init_weights=start, init_partial=True, freeze=("fnet",))
    with pytest.raises(InputError, match=r"freeze: \['fnet\..*random initial values"):
        train(cfg, tmp_path / "bad", log=_quiet)
    train(attrs.evolve(cfg, freeze=()), tmp_path / "ok", log=_quiet)  # without freeze the same start runs
