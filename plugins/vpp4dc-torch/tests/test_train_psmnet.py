"""``vpp4dc train --matcher psmnet`` (design 3) and ``--init-weights`` (warm starts)."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc_torch.psmnet import PSMNet, PSMNetMatcher  # noqa: E402
from vpp4dc_torch.train import TrainConfig, build_model, psmnet_loss, train  # noqa: E402

from vpp4dc.errors import InputError  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")


def _quiet(line: str) -> None:
    pass


def test_training_forward_gives_three_outputs_the_last_equal_to_inference():
    torch.manual_seed(0)
    net = PSMNet(192)
    net.train()
    for mod in net.modules():  # training keeps batch norm frozen
        if isinstance(mod, torch.nn.BatchNorm2d | torch.nn.BatchNorm3d):
            mod.eval()
    x = torch.randn(1, 3, 256, 256)
    y = torch.roll(x, -5, dims=3)
    preds: list[torch.Tensor] = []
    with torch.no_grad():
        out = net(x, y, predictions=preds)
        assert len(preds) == 3 and all(p.shape == (1, 256, 256) for p in preds)
        assert out is preds[-1]
        net.eval()
        ref = net(x, y)
    torch.testing.assert_close(preds[-1], ref, rtol=0, atol=0)
    assert not torch.equal(preds[0], preds[2])


def test_psmnet_loss_is_the_weighted_smooth_l1_below_max_disparity():
    gt = torch.tensor([[[[1.0, 2.0, 250.0, 4.0]]]])
    valid = torch.tensor([[[[True, True, True, False]]]])
    preds = [torch.tensor([[[1.5, 2.0, 0.0, 9.0]]]), torch.tensor([[[1.0, 5.0, 0.0, 9.0]]]),
             torch.tensor([[[1.0, 2.0, 0.0, 9.0]]])]
    # valid and < 192: the first two pixels; smooth-L1 means: 0.0625, 1.25, 0
    want = 0.5 * (0.125 / 2) + 0.7 * (2.5 / 2) + 1.0 * 0.0
    assert float(psmnet_loss(preds, gt, valid)) == pytest.approx(want)
    with pytest.raises(InputError, match="expected 3 predictions"):
        psmnet_loss(preds[:2], gt, valid)


def test_psmnet_config_is_checked():
    with pytest.raises(InputError, match="at least 256 x 256"):
        TrainConfig(matcher="psmnet", crop=(128, 160))
    with pytest.raises(InputError, match="no initial-disparity input"):
        TrainConfig(matcher="psmnet", crop=(256, 256), init_from_hints=True)
    with pytest.raises(InputError, match="can train"):
        TrainConfig(matcher="igev-stereo")


def test_psmnet_fine_tune_steps_from_given_weights_and_the_result_loads_as_a_matcher(tmp_path):
    torch.manual_seed(3)
    start = {k: v for k, v in PSMNet(192).state_dict().items() if not k.endswith("num_batches_tracked")}
    torch.save({"state_dict": {f"module.{k}": v for k, v in start.items()}}, tmp_path / "start.tar")
    cfg = TrainConfig(matcher="psmnet", init_weights=str(tmp_path / "start.tar"), crop=(256, 256), steps=2,
                      batch_size=1, lr=1e-4, checkpoint_every=1, val_every=0)
    model = build_model(cfg, torch.device("cpu"))
    for k, v in start.items():   # the run starts from the given weights, not from its seed
        assert torch.equal(model.state_dict()[k], v), k
    summary = train(cfg, tmp_path / "run", log=_quiet)
    assert summary["step"] == 2 and np.isfinite(summary["loss_last"])
    run = tmp_path / "run"
    assert json.loads((run / "model.json").read_text()) == {
        "matcher": "psmnet", "weights": summary["weights"].rsplit("/", 1)[-1], "options": {"max_disparity": 192}}
    m = PSMNetMatcher(weights=summary["weights"], device="cpu")
    trained = m.model.state_dict()
    assert any(not torch.equal(trained[k].float(), start[k].float().half().float())
               for k in start if start[k].is_floating_point())  # it moved
    d = m.compute(np.zeros((40, 60, 3), np.float32), np.zeros((40, 60, 3), np.float32))
    assert d.shape == (40, 60) and np.isfinite(d).all()


def test_init_weights_warm_starts_raft_from_a_run_checkpoint(tmp_path):
    cfg = TrainConfig(config="tiny", steps=2, batch_size=1, crop=(64, 96), iters=2, checkpoint_every=1)
    train(cfg, tmp_path / "a", log=_quiet)
    ckpt = tmp_path / "a" / "checkpoints" / "step_000002.pt"
    saved = torch.load(ckpt, weights_only=True)["model"]
    warm = TrainConfig(config="tiny", steps=2, batch_size=1, crop=(64, 96), iters=2, seed=5,
                       init_weights=str(ckpt))
    model = build_model(warm, torch.device("cpu"))
    assert all(torch.equal(model.state_dict()[k], v) for k, v in saved.items())
    cold = build_model(TrainConfig(config="tiny", crop=(64, 96), seed=5), torch.device("cpu"))
    assert not all(torch.equal(cold.state_dict()[k], v) for k, v in saved.items())
    with pytest.raises(Exception, match="does not exist"):
        build_model(TrainConfig(config="tiny", crop=(64, 96), init_weights=str(tmp_path / "nope.pt")),
                    torch.device("cpu"))


def test_training_normalises_as_inference_does():
    from vpp4dc_torch.psmnet import normalize_and_pad, normalize_images

    g = np.random.default_rng(0)
    image = g.integers(0, 256, (256, 272, 3)).astype(np.float32)  # already a valid size: no padding
    inference, top, right = normalize_and_pad(image)
    batch = torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))[None]
    assert (top, right) == (0, 0) and torch.equal(normalize_images(batch), inference)
    assert float(normalize_images(torch.zeros(1, 3, 1, 1))[0, 0, 0, 0]) == pytest.approx(-0.485 / 0.229)
