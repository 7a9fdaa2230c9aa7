"""docs/five_steps.py composes the README's five Python steps; it runs here, and the README's
blocks must be the script's steps verbatim (so the README shows only what runs)."""

from __future__ import annotations

import importlib.util
import re
import runpy
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "five_steps.py"


def readme_steps() -> list[str]:
    """The Python blocks of the README's "Use it from Python" section, in order."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Use it from Python", 1)[1].split("\n## ", 1)[0]
    return [b.strip("\n") for b in re.findall(r"```python\n(.*?)```", section, flags=re.S)]


def script_steps() -> list[str]:
    """The ``# --- step N`` ... ``# --- end`` bodies of docs/five_steps.py, dedented."""
    text = SCRIPT.read_text(encoding="utf-8")
    bodies = re.findall(r"# --- step \d+: [^\n]*\n(.*?)\n\s*# --- end", text, flags=re.S)
    return [textwrap.dedent(b).strip("\n") for b in bodies]


def test_the_readme_shows_the_five_steps_of_the_script_verbatim():
    steps = script_steps()
    assert len(steps) == 5
    assert readme_steps() == steps


def test_the_five_steps_run_and_give_what_the_readme_says():
    if importlib.util.find_spec("vpp4dc_onnx") is None and importlib.util.find_spec("vpp4dc_torch") is None:
        pytest.skip("step 3 needs the shipped network: neither vpp4dc-onnx nor vpp4dc-torch is installed")
    pytest.importorskip("skimage", reason="the embedded sample ships with scikit-image (vpp4dc[demo])")
    from vpp4dc import depth_metrics

    result = runpy.run_path(str(SCRIPT))["main"]()
    s = result["sample"]
    hints = s.sparse_depth > 0

    def mae(completion) -> float:
        return depth_metrics(completion.depth, s.gt_depth, exclude=hints).mae

    # step 1 and 2: dense, finite depth; step 3: the network beats VPP + SGM on non-hint pixels
    for key in ("sgm", "variant", "network"):
        assert np.isfinite(result[key].depth).all() and result[key].depth.shape == s.gt_depth.shape
    assert result["pipelines"]["variant"].pattern != result["pipelines"]["sgm"].pattern
    assert mae(result["network"]) < mae(result["sgm"]) < 0.1
    # step 5: two frames with their own intrinsics, each equal to completing it alone
    net = result["pipelines"]["network"]
    outs, frames = result["batch"], result["frames"]
    assert [o.depth.shape for o in outs] == [(192, 256), (192, 256)]
    assert frames[0][2] != frames[1][2]
    for out, (image, sparse, k) in zip(outs, frames):
        alone = net.complete(image, sparse, k).depth
        np.testing.assert_allclose(out.depth, alone, rtol=0.02)
