"""The shipped weights: ``create_matcher("raft-stereo", weights="vpp-synth")`` loads offline, is
checked, and is a trained network (better than the interpolated hints it starts from)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="needs torch (pip install vpp4dc-torch)")
pytest.importorskip("safetensors", reason="needs safetensors (a vpp4dc-torch dependency)")

from safetensors import safe_open  # noqa: E402
from vpp4dc_torch import pretrained  # noqa: E402

from vpp4dc.training.augmentation import ProceduralSource, VPPAugmentation, sample_rng  # noqa: E402
from vpp4dc.errors import InputError, PluginError  # noqa: E402
from vpp4dc.io import file_sha256  # noqa: E402
from vpp4dc.matching.registry import create_matcher  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_thread")

#: the shipped network's EPE on held-out procedural scenes, at most this times the interpolated hints' EPE
MAX_EPE_RATIO = 0.70


def test_every_shipped_file_is_float16_safetensors_under_20_mb_with_a_card():
    entries = pretrained.list_weights()
    assert [w.name for w in pretrained.list_weights("raft-stereo")] == ["vpp-synth", "vpp-synth-v2"]
    for w in entries:
        assert w.path.is_file(), w.path
        assert w.path.stat().st_size <= 20 * 1024 * 1024
        assert file_sha256(w.path) == w.sha256
        with safe_open(str(w.path), framework="pt") as f:
            dtypes = {f.get_tensor(k).dtype for k in f.keys()}
            meta = json.loads(f.metadata()["vpp4dc"])
            assert meta["config"]["matcher"] == w.matcher and meta["step"] > 0
            # no path of the machine that trained them: file names only
            assert not [v for v in meta["config"].values() if isinstance(v, str) and ("/" in v or "\\" in v)]
        assert torch.float32 not in dtypes and torch.float16 in dtypes
        card = w.card.read_text()
        assert w.sha256 in card and f'weights="{w.name}"' in card and "Validation curve" in card
        assert set(w.fixed) <= set(w.options)


def test_the_name_fills_in_the_options_the_weights_were_trained_with():
    m = create_matcher("raft-stereo", weights="vpp-synth", device="cpu")
    assert m.config == "small" and m.context_variant and m.normalize and m.init_from_hints
    assert m.info.uses_context and m.info.uses_hints
    assert m.iters == 12
    assert create_matcher("raft-stereo", weights="vpp-synth", iters=3, device="cpu").iters == 3  # a default


@pytest.mark.parametrize("option", [{"config": "default"}, {"context_variant": False}, {"normalize": False},
                                    {"init_from_hints": False}, {"init": "linear"}])
def test_options_that_contradict_the_weights_are_refused(option):
    key = next(iter(option))
    with pytest.raises(InputError, match=f"trained with {key}="):
        create_matcher("raft-stereo", weights="vpp-synth", **option)


def test_an_unknown_name_lists_the_shipped_ones():
    with pytest.raises(InputError, match="neither a file nor a shipped name; shipped: vpp-synth"):
        create_matcher("raft-stereo", weights="vpp-synthetic")


def test_a_damaged_file_is_refused(tmp_path, monkeypatch):
    entry = pretrained.get_weights("raft-stereo", "vpp-synth")
    copy = tmp_path / entry.file
    shutil.copyfile(entry.path, copy)
    data = bytearray(copy.read_bytes())
    data[-100] ^= 0xFF
    copy.write_bytes(bytes(data))
    monkeypatch.setattr(pretrained, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(PluginError, match="sha256 .* damaged or replaced"):
        create_matcher("raft-stereo", weights="vpp-synth")
    copy.unlink()
    with pytest.raises(PluginError, match="missing from the installed vpp4dc-torch"):
        create_matcher("raft-stereo", weights="vpp-synth")


def test_a_local_file_named_like_a_tag_never_shadows_the_shipped_weights(tmp_path, monkeypatch):
    # issue 16 item 7: a file `vpp-synth` in the working directory used to replace the shipped,
    # sha256-checked weights silently (and without their options)
    from safetensors.torch import load_file

    entry = pretrained.get_weights("raft-stereo", "vpp-synth")
    state = load_file(str(entry.path))
    torch.save({k: torch.zeros_like(v) for k, v in state.items()}, tmp_path / "vpp-synth")  # hostile stand-in
    monkeypatch.chdir(tmp_path)
    resolved = pretrained.resolve_options("raft-stereo", {"weights": "vpp-synth"})
    assert Path(resolved["weights"]) == entry.path and resolved["init_from_hints"] and resolved["normalize"]
    m = create_matcher("raft-stereo", weights="vpp-synth", device="cpu")
    assert m.init_from_hints and m.normalize  # the shipped weights and their card's options
    # the local file is reachable, but only as a path (given as ./vpp-synth): loaded as given
    local = pretrained.resolve_options("raft-stereo", {"weights": "./vpp-synth", "config": "small"})
    assert local == {"weights": "./vpp-synth", "config": "small"}
    # an unknown bare word that names a local file says how to give the file
    (tmp_path / "mine").write_bytes(b"x")
    with pytest.raises(InputError, match=r"a bare word is a tag, never a file: give the file 'mine' here as ./mine"):
        pretrained.resolve_options("raft-stereo", {"weights": "mine"})


def test_the_shipped_file_given_by_its_path_gets_its_cards_options(tmp_path):
    # issue 16 item 7: the shipped file given by path used to load without its options (MAE 6.8e8 m)
    entry = pretrained.get_weights("raft-stereo", "vpp-synth")
    copy = tmp_path / "renamed.safetensors"
    shutil.copyfile(entry.path, copy)
    for path in (entry.path, copy):
        resolved = pretrained.resolve_options("raft-stereo", {"weights": str(path)})
        assert resolved["weights"] == str(path)
        assert {k: resolved[k] for k in entry.options} == dict(entry.options)
        m = create_matcher("raft-stereo", weights=str(path), device="cpu")
        assert m.init_from_hints and m.normalize
        with pytest.raises(InputError, match="trained with normalize=True"):
            create_matcher("raft-stereo", weights=str(path), normalize=False)


def test_the_shipped_network_beats_the_hints_it_starts_from_on_held_out_procedural_scenes():
    """Held-out samples (stream 1, as the run's validation): a trained network, not a copy of its input,
    with the margin over the interpolation its card records (computed here on the same samples)."""
    m = create_matcher("raft-stereo", weights="vpp-synth", device="cpu")
    aug = VPPAugmentation(crop=(128, 160), init="nearest")
    src = ProceduralSource(128, 160)
    net, interp = [], []
    for k in range(12):
        rng = sample_rng(0, k, 1)
        image, disparity = src.frame(rng, k)
        s = aug(rng, image, disparity)
        hints = np.where(s.hints > 0, s.hints, np.nan).astype(np.float32)
        d = m.compute(s.left, s.right, context=s.context, hints=hints)
        assert d.shape == s.disparity.shape and d.dtype == np.float32
        v = s.valid
        net.append(np.abs(np.nan_to_num(d[v], nan=0.0) - s.disparity[v]))
        interp.append(np.abs(s.init[v] - s.disparity[v]))
    net_epe, interp_epe = np.concatenate(net).mean(), np.concatenate(interp).mean()
    print(f"network EPE {net_epe:.3f} px, interpolated hints {interp_epe:.3f} px")
    # the card's validation: 0.822 px vs 1.297 px (0.63x, 16 frames); these 12 samples give 0.849 vs 1.432
    # px (0.59x): keep (close to) that margin, not merely "better than its input"
    assert net_epe <= MAX_EPE_RATIO * interp_epe, (
        f"network EPE {net_epe:.3f} px = {net_epe / interp_epe:.2f}x the interpolated hints' {interp_epe:.3f} px "
        f"(here when shipped: 0.59x; allowed: {MAX_EPE_RATIO}x)")


def test_eval_records_the_shipped_file_behind_the_name():
    from vpp4dc.completion.methods import MethodSpec, build_method

    entry = pretrained.get_weights("raft-stereo", "vpp-synth")
    spec = MethodSpec.parse('{"label": "s", "kind": "vpp", "name": "raft-stereo", "options": {"weights": "vpp-synth"}}')
    rec = build_method(spec).weights
    assert rec == {"name": "vpp-synth", "file": entry.file, "bytes": entry.path.stat().st_size, "sha256": entry.sha256}


def test_the_docs_site_shows_the_card_of_every_shipped_file():
    from pathlib import Path

    docs = Path(__file__).resolve().parents[3] / "docs" / "weights.md"
    if not docs.is_file():
        pytest.skip(f"not a checkout of the repository ({docs} is not here)")
    page = pretrained.cards_page()
    for w in pretrained.list_weights():
        assert w.card.read_text().rstrip("\n") in page
    assert docs.read_text() == page, "rerun tools/ship_weights.py (docs/weights.md is stale)"


def test_v2_fills_in_its_options_and_lets_the_start_be_chosen():
    m = create_matcher("raft-stereo", weights="vpp-synth-v2", device="cpu")
    assert (m.config, m.iters, m.init) == ("fast-residual", 4, "linear")
    assert m.context_variant and m.normalize and m.init_from_hints
    # trained with both starts (init mixed): nearest is allowed, the architecture is not
    assert create_matcher("raft-stereo", weights="vpp-synth-v2", init="nearest", device="cpu").init == "nearest"
    with pytest.raises(InputError, match="were trained with config='fast-residual'"):
        create_matcher("raft-stereo", weights="vpp-synth-v2", config="small", device="cpu")


def test_weights_command_lists_and_checks_without_importing_torch(tmp_path, monkeypatch, capsys):
    import subprocess
    import sys

    code = ("import sys; from vpp4dc.cli import main; rc = main(['weights', '--check']); "
            "assert 'torch' not in sys.modules, 'torch was imported'; sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert [(r["name"], r["matcher"], r["ok"]) for r in rows] == [("vpp-synth", "raft-stereo", True),
                                                                  ("vpp-synth-v2", "raft-stereo", True)]

    from vpp4dc.cli import main

    entry = pretrained.get_weights("raft-stereo", "vpp-synth")
    (tmp_path / entry.file).write_bytes(b"not the weights")
    monkeypatch.setattr(pretrained, "WEIGHTS_DIR", tmp_path)
    assert main(["weights", "--check"]) == 1
    captured = capsys.readouterr()
    assert json.loads(captured.out)[0]["ok"] is False and "missing or damaged" in captured.err
