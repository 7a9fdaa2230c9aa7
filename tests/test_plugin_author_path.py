"""The plugin author's path: expected failures and ids of parametrize_with_checks, one options
flag, readable CLI warnings, `vpp4dc plugins | head`, `vpp4dc new-plugin`, the pipeline's
contract watch and whole descriptions in `vpp4dc plugins`."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pluggy
import pytest
import tomllib

from vpp4dc.cli import EXIT_BROKEN_PIPE, format_cli_warning, main
from vpp4dc.completion.pipeline import Pipeline
from vpp4dc.geometry.camera import Intrinsics
from vpp4dc.geometry.rig import VirtualRig
from vpp4dc.matching import hookspecs
from vpp4dc.matching import opencv_matchers as vpp4dc_opencv
from vpp4dc.matching.matcher import MatcherInfo
from vpp4dc.matching.registry import create_matcher, report, summary_line
from vpp4dc.testing import (
    CHECKS,
    CheckResult,
    check_matcher,
    matcher_labels,
    parametrize_with_checks,
    skip_reason,
)

ROOT = Path(__file__).resolve().parents[1]
FAST = {"num_disparities": 16}
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


class WrongDtype:
    """Returns float64: fails output_contract (and only the checks that read the dtype)."""

    info = MatcherInfo(name="wrongdtype", max_disparity=32.0)

    def compute(self, left, right, *, context=None, hints=None):
        return np.full(np.shape(left)[:2], 6.0, dtype=np.float64)


# --------------------------------------------------------------------------- parametrize_with_checks


def _ids(mark) -> list[str]:
    return [p.id for p in mark.args[1]]


def _xfail_reasons(mark) -> dict[str, str]:
    return {p.id: m.kwargs["reason"] for p in mark.args[1] for m in p.marks if m.name == "xfail"}


def test_expected_failed_checks_mark_those_checks_xfail_with_the_reason():
    mark = parametrize_with_checks([WrongDtype(), "bm"], options={"bm": FAST},
                                   expected_failed_checks={"wrongdtype": {"output_contract": "float64 on purpose"}})
    assert _xfail_reasons(mark) == {"wrongdtype-output_contract": "float64 on purpose"}
    # scikit-learn's form: a callable matcher -> {check: reason}; and a flat dict for every matcher
    by_fn = parametrize_with_checks(
        [WrongDtype(), "bm"], options={"bm": FAST},
        expected_failed_checks=lambda m: {"odd_sizes": "why"} if m.info.name == "bm" else None)
    assert _xfail_reasons(by_fn) == {"bm-odd_sizes": "why"}
    flat = parametrize_with_checks([WrongDtype()], expected_failed_checks={"deterministic": "seeded elsewhere"})
    assert _xfail_reasons(flat) == {"wrongdtype-deterministic": "seeded elsewhere"}


@pytest.mark.parametrize(("expected", "match"), [
    ({"wrongdtype": {"no_such_check": "x"}}, r"unknown check\(s\) \['no_such_check'\]"),
    ({"nobody": {"odd_sizes": "x"}}, r"no matcher labelled \['nobody'\].*\['wrongdtype'\]"),
    ({"wrongdtype": "float64"}, r"\['wrongdtype'\] are matcher labels, not checks"),
])
def test_bad_expected_failed_checks_are_errors_naming_the_problem(expected, match):
    with pytest.raises(ValueError, match=match):
        parametrize_with_checks([WrongDtype()], expected_failed_checks=expected)


def test_one_matcher_as_name_and_as_object_gets_distinct_documented_ids():
    mark = parametrize_with_checks(["sgm", vpp4dc_opencv.SGMMatcher(**FAST), vpp4dc_opencv.SGMMatcher(**FAST)],
                                   options={"sgm": FAST})
    ids = _ids(mark)
    assert len(ids) == len(set(ids)) == 3 * len(CHECKS)
    assert ids[:len(CHECKS)] == [f"sgm-{c}" for c in CHECKS]  # the name keeps the documented id
    assert "sgm_object-odd_sizes" in ids and "sgm_object2-odd_sizes" in ids
    assert matcher_labels([vpp4dc_opencv.SGMMatcher(**FAST), "sgm"]) == ["sgm_object", "sgm"]
    with pytest.raises(ValueError, match=r"\['sgm'\] listed twice"):
        parametrize_with_checks(["sgm", "sgm"])
    with pytest.raises(TypeError, match="must be a list"):
        parametrize_with_checks("sgm")


def test_pytest_runs_expected_failures_as_xfailed_and_takes_vpp4dc_matcher_options(tmp_path):
    (tmp_path / "test_mine.py").write_text(
        "import numpy as np\n"
        "from vpp4dc.matching.matcher import MatcherInfo\n"
        "from vpp4dc.testing import parametrize_with_checks\n"
        "class WrongDtype:\n"
        "    info = MatcherInfo(name='wrongdtype', max_disparity=32.0)\n"
        "    def compute(self, left, right, *, context=None, hints=None):\n"
        "        return np.full(np.shape(left)[:2], 6.0, dtype=np.float64)\n"
        "@parametrize_with_checks([WrongDtype()], expected_failed_checks={'wrongdtype': "
        "{'output_contract': 'float64 on purpose'}})\n"
        "def test_kit(matcher, check):\n"
        "    if check.__name__ != 'check_output_contract':\n"
        "        return\n"
        "    check(matcher)\n")
    cmd = [sys.executable, "-m", "pytest", "-q", "-rxX", "-p", "no:cacheprovider", "-p", "vpp4dc.testing.pytest_plugin",
           "--vpp4dc-matcher", "bm", "--vpp4dc-matcher-options", '{"num_disparities": 16}', str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, env=ENV, timeout=300)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "XFAIL" in text and "wrongdtype-output_contract" in text and "float64 on purpose" in text
    assert "1 xfailed" in text and "deprecated" not in text
    bm = create_matcher("bm", **FAST)
    skipped = sum(skip_reason(c, bm, "bm") is not None for c in CHECKS)  # e.g. batch: bm has no compute_batch
    # the kit's items for bm with its options (a wrong option would fail them), and test_kit's other checks
    assert f"{len(CHECKS) - skipped + len(CHECKS) - 1} passed, {skipped} skipped, 1 xfailed" in text


def test_check_result_check_is_the_check_name_and_is_documented():
    results = check_matcher("bm", options=FAST, checks=["signature", "odd_sizes"])
    assert [r.check for r in results] == ["signature", "odd_sizes"]
    assert "check: the check's name, a key of" in (CheckResult.__doc__ or "")
    docs = (ROOT / "docs/plugins.md").read_text(encoding="utf-8")
    assert "| `check` | the check's name" in docs and "expected_failed_checks" in docs


# --------------------------------------------------------------------------- the CLI


def test_test_matcher_takes_matcher_options_and_keeps_options_as_a_deprecated_alias(capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        assert main(["test-matcher", "bm", "--matcher-options", '{"num_disparities": 16}']) == 0
    with pytest.warns(FutureWarning, match="--options is deprecated: use --matcher-options"):
        assert main(["test-matcher", "bm", "--options", '{"num_disparities": 16}']) == 0
    assert main(["test-matcher", "bm", "--matcher-options", '{"num_disparities": 10}']) == 1  # not a multiple of 16
    assert "num_disparities" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="not both"):
        main(["test-matcher", "bm", "--matcher-options", "{}", "--options", "{}"])


def test_cli_warnings_read_vpp4dc_warning_without_a_source_line():
    cmd = [sys.executable, "-m", "vpp4dc", "test-matcher", "bm", "--options", '{"num_disparities": 16}']
    out = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stderr.splitlines() == [
        "vpp4dc: warning: test-matcher --options is deprecated: use --matcher-options, as complete, eval and sweep do"]
    assert format_cli_warning(RuntimeWarning("vpp4dc: skipping plugin 'x'"), RuntimeWarning, "f.py", 3) == \
        "vpp4dc: warning: skipping plugin 'x'\n"


def test_plugins_into_a_closed_pipe_ends_without_a_traceback():
    proc = subprocess.Popen([sys.executable, "-m", "vpp4dc", "plugins"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=ENV)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # as `| head` does once it has its lines
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == EXIT_BROKEN_PIPE
    assert "Traceback" not in err and "BrokenPipeError" not in err and "Exception ignored" not in err, err


def test_main_returns_the_broken_pipe_code_for_any_command(monkeypatch):
    class Closed:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stdout", Closed())
    assert main(["plugins"]) == EXIT_BROKEN_PIPE


def test_plugin_descriptions_are_whole_sentences_or_end_in_an_ellipsis():
    doc = """RAFT-Stereo (Lipson et al. 2021), default / realtime configs,
    optional RGB context; needs weights=FILE. More text.

    Body."""
    assert summary_line(doc) == ("RAFT-Stereo (Lipson et al. 2021), default / realtime configs, optional RGB "
                                 "context; needs weights=FILE.")
    long = summary_line("word " * 100, limit=40)
    assert long.endswith("...") and len(long) <= 40 and long[:-3].split() == ["word"] * len(long[:-3].split())
    assert summary_line("") == ""
    for entry in report()["matchers"]:
        text = entry["description"]
        assert text.endswith((".", ")", "...")) or len(text.split()) < 20, text


# --------------------------------------------------------------------------- vpp4dc new-plugin


def test_new_plugin_writes_a_distribution_that_registers_and_passes_its_own_tests(tmp_path, capsys):
    assert main(["new-plugin", "my-sad", "-o", str(tmp_path)]) == 0
    root = tmp_path / "vpp4dc-my-sad"
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()) == [
        "README.md", "pyproject.toml", "tests/test_conformance.py", "vpp4dc_my_sad/__init__.py"]
    meta = tomllib.loads((root / "pyproject.toml").read_text())
    assert meta["project"]["name"] == "vpp4dc-my-sad"
    assert meta["project"]["entry-points"]["vpp4dc"] == {"my-sad": "vpp4dc_my_sad"}
    sys.path.insert(0, str(root))
    try:
        module = importlib.import_module("vpp4dc_my_sad")
        pm = pluggy.PluginManager("vpp4dc")  # as the registry loads an entry point
        pm.add_hookspecs(hookspecs)
        pm.register(module, name="my-sad")
        registered: dict = {}
        pm.hook.register_matchers(register=lambda name, factory, **kw: registered.setdefault(name, factory))
        assert set(registered) == {"my-sad"}
        matcher = registered["my-sad"](max_disparity=32)
        results = check_matcher(matcher, on_fail="return")
        skips = {c for c in CHECKS if skip_reason(c, matcher, None) is not None}
        assert "recreatable_from_name" in skips  # an object, not a name: the rest runs
        assert {r.check for r in results if r.status != "pass"} == skips
        assert {r.status for r in results if r.check in skips} == {"skip"}
    finally:
        sys.path.remove(str(root))
        sys.modules.pop("vpp4dc_my_sad", None)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=root, timeout=300,
                         env={**ENV, "PYTHONPATH": str(root) + os.pathsep + ENV["PYTHONPATH"]})
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{len(CHECKS) - len(skips) + 1} passed, {len(skips)} skipped" in out.stdout  # + the hook's test


@pytest.mark.parametrize("name", ["", "Mine", "my sad", "../x", "9lives", "a--b", "é"])
def test_new_plugin_refuses_a_bad_name(tmp_path, capsys, name):
    assert main(["new-plugin", name, "-o", str(tmp_path)]) == 1
    assert "not a valid name" in capsys.readouterr().err and not any(tmp_path.iterdir())


def test_new_plugin_never_overwrites_and_leaves_nothing_half_written(tmp_path, capsys):
    assert main(["new-plugin", "mine", "-o", str(tmp_path)]) == 0
    (tmp_path / "vpp4dc-mine" / "README.md").write_text("mine")
    assert main(["new-plugin", "mine", "-o", str(tmp_path)]) == 1
    assert "exists already" in capsys.readouterr().err
    assert (tmp_path / "vpp4dc-mine" / "README.md").read_text() == "mine"
    (tmp_path / "file").write_text("")
    assert main(["new-plugin", "mine", "-o", str(tmp_path / "file")]) == 1
    assert "cannot write the plugin" in capsys.readouterr().err


def test_the_plugin_docs_point_to_new_plugin_not_to_contrib_folders():
    docs = (ROOT / "docs/plugins.md").read_text(encoding="utf-8")
    assert "vpp4dc new-plugin mine" in docs and "contrib/plugin-template" not in docs
    assert "--options '" not in docs and "--matcher-options" in docs


# --------------------------------------------------------------------------- the pipeline's contract watch


class Scribbler:
    """Writes into its left input (breaks the contract) and returns 8 px everywhere."""

    def __init__(self, max_disparity: float = 32.0, out: float = 8.0) -> None:
        self.info = MatcherInfo(name="scribbler", max_disparity=max_disparity)
        self.out, self.write = out, True

    def compute(self, left, right, *, context=None, hints=None):
        if self.write:
            left[0, 0] += 1.0
        return np.full(left.shape[:2], self.out, np.float32)


def _frame() -> tuple[Pipeline, np.ndarray, np.ndarray]:
    h, w = 40, 64
    rig = VirtualRig(Intrinsics(fx=100.0, fy=100.0, cx=w / 2, cy=h / 2), baseline=0.2)
    sparse = np.zeros((h, w), np.float32)
    sparse[::4, ::4] = 2.5  # 8 px of virtual disparity
    image = np.random.default_rng(0).uniform(0, 255, (h, w, 3)).astype(np.float32)
    return rig, image, sparse


def _contract(issues) -> list[str]:
    return [i for i in issues if "conformance kit" in i]


def test_the_pipeline_notices_a_matcher_that_modifies_its_inputs_on_the_first_frame():
    rig, image, sparse = _frame()
    matcher = Scribbler()
    pipe = Pipeline(rig, matcher)
    with pytest.warns(RuntimeWarning, match=r"matcher 'scribbler': its compute modified its input\(s\) left .*"
                                            r"check_matcher\(matcher\)"):
        first = pipe.complete(image, sparse)
    assert len(_contract(first.issues)) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        second = pipe.complete(image, sparse)  # checked once per matcher: no second checksum, no warning
    assert _contract(second.issues) == []
    honest = Pipeline(rig, vpp4dc_opencv.SGMMatcher(**FAST)).complete(image, sparse)  # no false alarm
    assert _contract(honest.issues) == []


def test_the_pipeline_notices_a_matcher_above_its_max_disparity_and_names_test_matcher(monkeypatch):
    rig, image, sparse = _frame()
    matcher = Scribbler(max_disparity=20.0, out=22.0)
    matcher.write = False
    monkeypatch.setattr("vpp4dc.matching.registry.matcher_origin", lambda name: "vpp4dc-scribbler")
    with pytest.warns(RuntimeWarning, match=r"matcher 'scribbler': its output reaches 22 px, above its declared "
                                            r"max_disparity 20 px; run `vpp4dc test-matcher scribbler`"):
        result = Pipeline(rig, matcher, fill_holes=False).complete(image, sparse)
    assert len(_contract(result.issues)) == 1
    again = Pipeline(rig, matcher, fill_holes=False).complete(image, sparse)  # every frame's issues say it
    assert len(_contract(again.issues)) == 1
