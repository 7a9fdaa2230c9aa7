"""Hostile and broken checkpoints (rows of docs/robustness.md): refused with PluginError, no code run."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")

from vpp4dc_torch.common import load_into, load_state_dict  # noqa: E402

from vpp4dc.errors import InputError, MissingFileError, PluginError  # noqa: E402


class _Marker:
    """Unpickling this calls ``open(marker, "w")``: it creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (open, (str(self.marker), "w"))


def _load(path: Path) -> dict[str, torch.Tensor]:
    return load_state_dict(path, network="tiny", where="nowhere")


class Tiny(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 4, 3)
        self.head = torch.nn.Linear(4, 2)


def test_malicious_pickle_checkpoint_is_refused_without_running_it(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    for name, payload in (("wrapped.pth", {"state_dict": _Marker(marker)}), ("bare.pt", _Marker(marker))):
        evil = tmp_path / name
        torch.save(payload, evil)
        with pytest.raises(PluginError, match=rf"tiny: refused to load .*{name}: it is not a plain tensor checkpoint"):
            _load(evil)
        assert not marker.exists()
    raw = tmp_path / "raw.pkl"  # a plain pickle (not a torch zip) with the same payload
    raw.write_bytes(pickle.dumps({"w": _Marker(marker)}))
    with pytest.raises(PluginError, match="refused to load"):
        _load(raw)
    assert not marker.exists()
    pickle.loads(raw.read_bytes())  # the control: an unsafe load runs the payload
    assert marker.exists()


def test_truncated_or_empty_checkpoint_is_refused(tmp_path: Path) -> None:
    good = tmp_path / "good.pth"
    torch.save(Tiny().state_dict(), good)
    cut = tmp_path / "cut.pth"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PluginError, match=r"refused to load .*cut.pth"):
        _load(cut)
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    with pytest.raises(PluginError, match=r"refused to load .*empty.pth"):
        _load(empty)
    with pytest.raises(MissingFileError, match="tiny: weights file .*nope.pth does not exist"):
        _load(tmp_path / "nope.pth")
    with pytest.raises(InputError, match="tiny: weights=... is required"):
        load_state_dict(None, network="tiny", where="nowhere")


def test_checkpoint_that_is_not_a_tensor_dict_is_refused(tmp_path: Path) -> None:
    for i, obj in enumerate(([1, 2, 3], {"conv.weight": [1.0, 2.0]}, {"epoch": 3})):
        bad = tmp_path / f"bad{i}.pth"
        torch.save(obj, bad)
        with pytest.raises(PluginError, match=r"does not hold a \{name: tensor\} state dict"):
            _load(bad)


def test_checkpoint_with_missing_and_extra_keys_is_named(tmp_path: Path) -> None:
    state = Tiny().state_dict()
    del state["head.bias"]
    state["module.extra.weight"] = torch.zeros(1)
    p = tmp_path / "keys.pth"
    torch.save({"state_dict": state}, p)
    with pytest.raises(PluginError, match="tiny: checkpoint .* does not fit the model") as err:
        load_into(Tiny(), _load(p), network="tiny", source=str(p))
    msg = str(err.value)
    assert "1 missing key(s), e.g. ['head.bias']" in msg and "1 unexpected key(s), e.g. ['extra.weight']" in msg


def test_checkpoint_with_wrong_shapes_is_named(tmp_path: Path) -> None:
    state = Tiny().state_dict()
    state["conv.weight"] = torch.zeros(4, 1, 3, 3)  # a grey-input network's weights
    p = tmp_path / "shape.pth"
    torch.save(state, p)
    model = Tiny()
    before = model.conv.weight.detach().clone()
    with pytest.raises(PluginError, match=r"1 shape mismatch\(es\), e.g. \['conv.weight: checkpoint \(4, 1, 3, 3\) vs model \(4, 3, 3, 3\)'\]"):
        load_into(model, _load(p), network="tiny", source=str(p))
    assert torch.equal(model.conv.weight, before)  # nothing half-loaded


# --------------------------------------------------------------------------- issue 16 item 12


def test_corrupt_or_pickled_safetensors_is_refused_not_a_raw_safetensor_error(tmp_path: Path) -> None:
    pytest.importorskip("safetensors")
    from safetensors.torch import save_file

    marker = tmp_path / "pwned"
    pickled = tmp_path / "pickled.safetensors"
    pickled.write_bytes(pickle.dumps({"w": _Marker(marker)}))  # a pickle renamed to .safetensors
    good = tmp_path / "good.safetensors"
    save_file(Tiny().state_dict(), str(good))
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\xff" * 64)
    for bad in (pickled, cut, garbage):
        with pytest.raises(PluginError, match=rf"tiny: refused to load .*{bad.name}: it is not a valid safetensors file"):
            _load(bad)
    assert not marker.exists()
    assert set(_load(good)) == set(Tiny().state_dict())


def _tiny_cfg():
    from vpp4dc_torch.train import TrainConfig

    return TrainConfig(config="tiny", steps=2, batch_size=1, crop=(32, 64), iters=1, seed=0, checkpoint_every=1, keep=0)


def test_train_out_an_existing_file_is_a_clear_error_and_leaves_it(tmp_path: Path, capsys) -> None:
    from vpp4dc.cli import main
    from vpp4dc_torch.train import train

    target = tmp_path / "notes.txt"
    target.write_text("mine")
    with pytest.raises(InputError, match=r"--out .*notes.txt: is a file, not a run folder"):
        train(_tiny_cfg(), target, log=lambda line: None)
    assert main(["train", "--config", "tiny", "--steps", "1", "--crop", "32", "64", "--out", str(target)]) == 1
    assert "is a file, not a run folder" in capsys.readouterr().err
    assert target.read_text() == "mine"
    with pytest.raises(Exception, match=r"--out .*cannot create the run folder") as err:
        train(_tiny_cfg(), target / "run", log=lambda line: None)
    assert err.type.__name__ == "OutputError"


def test_train_resume_falls_back_from_a_truncated_or_pickled_checkpoint(tmp_path: Path) -> None:
    from vpp4dc_torch.train import train

    run = tmp_path / "run"
    lines: list[str] = []
    train(_tiny_cfg(), run, stop_after=1, log=lines.append)
    ckpts = run / "checkpoints"
    good = ckpts / "step_000001.pt"
    assert good.is_file()
    marker = tmp_path / "pwned"
    (ckpts / "step_000002.pt").write_bytes(good.read_bytes()[: good.stat().st_size // 3])  # truncated newest
    (ckpts / "step_000003.pt").write_bytes(pickle.dumps({"model": _Marker(marker)}))  # a hostile pickle
    done = train(_tiny_cfg(), run, resume=True, log=lines.append)
    assert done["step"] == 2 and not marker.exists()
    text = "\n".join(lines)
    assert "skipped 2 bad checkpoint(s)" in text and "step_000003.pt: unreadable (UnpicklingError" in text
    assert "resumed" in text and "from step_000001.pt" in text


def test_train_resume_with_no_readable_checkpoint_is_a_clear_error(tmp_path: Path, capsys) -> None:
    from vpp4dc_torch.train import load_resume_checkpoint

    bad = [tmp_path / "step_000001.pt", tmp_path / "step_000002.pt"]
    bad[0].write_bytes(b"")
    torch.save({"model": {}}, bad[1])
    with pytest.raises(PluginError, match=r"resume: no readable checkpoint in .*step_000002.pt: not a training "
                                          r"checkpoint \(missing \['optimizer'.*step_000001.pt: unreadable"):
        load_resume_checkpoint(bad, torch.device("cpu"), lambda line: None)
