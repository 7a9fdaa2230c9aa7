"""Weight averaging (`vpp4dc_torch.averaging`) and the recipe a card prints (`cli_train.train_command`)."""

from __future__ import annotations

import json

import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc_torch.averaging import average_checkpoints, average_state_dicts  # noqa: E402
from vpp4dc_torch.cli_train import config_from_args, train_command  # noqa: E402
from vpp4dc_torch.train import TrainConfig  # noqa: E402

from vpp4dc.cli import build_parser  # noqa: E402
from vpp4dc.errors import InputError, MissingFileError, PluginError  # noqa: E402


def _state(seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"conv.weight": torch.randn(4, 3, 3, 3, generator=g),
            "half": torch.randn(5, generator=g).half(),
            "bn.num_batches_tracked": torch.tensor(seed + 10)}


def test_the_mean_is_elementwise_in_each_tensors_dtype_and_counters_come_from_the_first():
    a, b, c = _state(0), _state(1), _state(2)
    mean = average_state_dicts([a, b, c])
    expected = (a["conv.weight"].double() + b["conv.weight"].double() + c["conv.weight"].double()) / 3
    assert torch.equal(mean["conv.weight"], expected.float())
    assert mean["half"].dtype == torch.float16
    assert torch.allclose(mean["half"].float(), (a["half"].float() + b["half"].float() + c["half"].float()) / 3,
                          atol=1e-3)
    assert int(mean["bn.num_batches_tracked"]) == 10
    # one state: itself, and the inputs are left as they were
    before = a["conv.weight"].clone()
    assert all(torch.equal(average_state_dicts([a])[k], a[k]) for k in a)
    assert torch.equal(a["conv.weight"], before)


def test_other_networks_and_no_input_are_errors_naming_the_problem():
    a = _state(0)
    with pytest.raises(InputError, match="no checkpoint"):
        average_state_dicts([])
    other = dict(a)
    other.pop("half")
    with pytest.raises(InputError, match="another network.*missing \\['half'\\]"):
        average_state_dicts([a, other], names=["a.pt", "b.pt"])
    wider = {**a, "conv.weight": torch.zeros(4, 3, 5, 5)}
    with pytest.raises(InputError, match="b.pt: conv.weight is \\(4, 3, 5, 5\\)"):
        average_state_dicts([a, wider], names=["a.pt", "b.pt"])


def test_checkpoint_files_of_every_kind_load_and_average(tmp_path):
    from safetensors.torch import save_file

    a, b = _state(0), _state(1)
    torch.save({"model": a, "step": 250, "optimizer": {}}, tmp_path / "step_000250.pt")   # a run's checkpoint
    torch.save(b, tmp_path / "plain.pt")                                                # a plain state dict
    save_file({k: v.contiguous() for k, v in b.items()}, str(tmp_path / "b.safetensors"))
    want = average_state_dicts([a, b])["conv.weight"]
    for second in ("plain.pt", "b.safetensors"):
        mean = average_checkpoints([tmp_path / "step_000250.pt", tmp_path / second])
        assert torch.equal(mean["conv.weight"], want)
    with pytest.raises(MissingFileError, match="nope.pt does not exist"):
        average_checkpoints([tmp_path / "step_000250.pt", tmp_path / "nope.pt"])
    torch.save({"step": 3}, tmp_path / "bad.pt")
    with pytest.raises(PluginError, match="bad.pt does not hold a"):
        average_checkpoints([tmp_path / "bad.pt"])


def test_the_averaged_benchmark_file_is_refused_over_an_existing_output(tmp_path):
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[3] / "benchmarks" / "average_checkpoints.py"
    spec = importlib.util.spec_from_file_location("average_checkpoints", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    torch.save(_state(0), tmp_path / "a.pt")
    torch.save(_state(1), tmp_path / "b.pt")
    assert mod.main([str(tmp_path / "mean.pt"), str(tmp_path / "a.pt"), str(tmp_path / "b.pt")]) == 0
    saved = torch.load(tmp_path / "mean.pt", weights_only=True)
    assert saved["averaged"] == ["a.pt", "b.pt"]
    assert torch.equal(saved["model"]["conv.weight"], average_state_dicts([_state(0), _state(1)])["conv.weight"])
    first = (tmp_path / "mean.pt").read_bytes()
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path / "mean.pt"), str(tmp_path / "a.pt")])
    assert (tmp_path / "mean.pt").read_bytes() == first


def _parsed(argv: list[str]) -> TrainConfig:
    return config_from_args(build_parser().parse_args(["train", *argv]))


@pytest.mark.parametrize("cfg", [
    TrainConfig(augmentation={"init": "nearest"}),
    TrainConfig(config="fast-residual", init_from_hints=True, init_weights="v1.safetensors", init_partial=True,
                steps=40000, batch_size=2, crop=(192, 320), lr=2e-4, iters=6, val_iters=6, val_every=500,
                checkpoint_every=250, keep=0, seed=1, relative_weight=4.0, freeze=("fnet", "cnet"),
                augmentation={"density": [0.0005, 0.2], "init": "mixed"}),
    TrainConfig(normalize=False, zero_init_head=True, mixed_precision=True, lr=1.5e-5, gamma=0.8,
                weight_decay=0.0, augmentation={"init": "linear"}),
], ids=["defaults", "v2-recipe", "flags"])
def test_the_printed_command_parses_back_to_the_same_config(cfg):
    argv = train_command(cfg, "runs/x")
    assert argv[-2:] == ["--out", "runs/x"]
    assert _parsed(argv) == cfg
    # and through JSON, as a card stores it
    assert TrainConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == _parsed(argv)
