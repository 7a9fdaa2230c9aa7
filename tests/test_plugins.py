"""The registry, with fake plugin distributions installed through entry-point metadata."""

from __future__ import annotations

import warnings

import pytest
from fake_dists import make_dist

from vpp4dc.matching import registry as plugins
from vpp4dc.errors import PluginError, UnknownNameError

FAKE_MATCHER = '''
import numpy as np
import vpp4dc
from vpp4dc.matching.matcher import MatcherInfo


class ConstantMatcher:
    """Constant disparity everywhere (a test matcher)."""

    def __init__(self, value=3.0):
        self.value = float(value)
        self.info = MatcherInfo(name="{name}", max_disparity=64)

    def compute(self, left, right, *, context=None, hints=None):
        return np.full(left.shape[:2], self.value, dtype=np.float32)


@vpp4dc.hookimpl
def register_matchers(register):
    register("{name}", ConstantMatcher)
'''




def test_third_party_matcher_is_discovered_through_its_entry_point(site):
    make_dist(site, "fake-vpp4dc-const", "fake_const_plugin", FAKE_MATCHER.format(name="const"))
    names = {r.name: r for r in plugins.list_matchers()}
    assert "const" in names
    assert names["const"].distribution == "fake-vpp4dc-const"
    assert names["const"].version == "1.2.3"
    assert names["const"].description.startswith("Constant disparity")
    m = plugins.create_matcher("const", value=7)
    assert m.value == 7.0
    assert plugins.matcher_origin("const") == "fake-vpp4dc-const"
    report = plugins.report()
    assert {"plugin": "fake_const_plugin", "distribution": "fake-vpp4dc-const", "version": "1.2.3"} in report["plugins"]


def test_core_patterns_are_registered():
    plugins.reset()
    names = [r.name for r in plugins.list_patterns()]
    assert names == sorted(names)
    assert {"random", "rgb", "adaptive"} <= set(names)
    assert all(r.distribution == "vpp4dc" for r in plugins.list_patterns() if r.name in ("random", "rgb", "adaptive"))
    p = plugins.create_pattern("adaptive", patch_size=7, sigma_i=2.0, values_from="rgb", grey=True)
    assert p.patch_size == 7 and p.channels == 1


def test_opencv_matchers_come_from_the_core_distribution():
    plugins.reset()
    names = {r.name: r.distribution for r in plugins.list_matchers()}
    assert names.get("sgm") == "vpp4dc"
    assert names.get("bm") == "vpp4dc"


def test_plugin_that_fails_to_import_is_reported_and_skipped(site):
    make_dist(site, "fake-broken", "fake_broken_plugin", "raise RuntimeError('boom at import')\n")
    make_dist(site, "fake-vpp4dc-ok", "fake_ok_plugin", FAKE_MATCHER.format(name="okm"))
    with pytest.warns(RuntimeWarning, match="fake_broken_plugin.*fake-broken.*boom at import"):
        names = [r.name for r in plugins.list_matchers()]
    assert "okm" in names  # the good plugin still loads
    broken = plugins.broken_plugins()
    assert len(broken) == 1
    assert broken[0].plugin == "fake_broken_plugin"
    assert broken[0].distribution == "fake-broken"
    assert "RuntimeError: boom at import" in broken[0].error
    assert plugins.report()["broken"][0]["distribution"] == "fake-broken"
    with pytest.raises(UnknownNameError, match="broken plugins: fake_broken_plugin"):
        plugins.create_matcher("nope")


def test_strict_mode_makes_a_broken_plugin_an_error(site, monkeypatch):
    make_dist(site, "fake-broken", "fake_broken_plugin2", "import does_not_exist_anywhere\n")
    monkeypatch.setenv(plugins.STRICT_ENV, "1")
    with pytest.raises(PluginError, match="fake_broken_plugin2.*fake-broken.*ModuleNotFoundError"):
        plugins.list_matchers()


def test_hook_that_raises_is_reported(site):
    source = '''
import vpp4dc

@vpp4dc.hookimpl
def register_matchers(register):
    raise ValueError("bad registration")
'''
    make_dist(site, "fake-raiser", "fake_raiser_plugin", source)
    with pytest.warns(RuntimeWarning, match="register_matchers raised"):
        plugins.list_matchers()
    assert plugins.broken_plugins()[0].distribution == "fake-raiser"


def test_duplicate_names_are_an_error_naming_both_distributions(site):
    make_dist(site, "fake-one", "fake_one_plugin", FAKE_MATCHER.format(name="twin"))
    make_dist(site, "fake-two", "fake_two_plugin", FAKE_MATCHER.format(name="twin"))
    both = r"'twin'.*two distributions.*fake-(one|two).*fake-(one|two)"
    with pytest.warns(RuntimeWarning, match=both):  # issue 16: the name is refused, the rest works
        assert "twin" not in {r.name for r in plugins.list_matchers()}
    with pytest.raises(PluginError, match=both):
        plugins.create_matcher("twin")


def test_duplicate_with_a_builtin_name(site):
    make_dist(site, "fake-sgm", "fake_sgm_plugin", FAKE_MATCHER.format(name="sgm"))
    with pytest.warns(RuntimeWarning, match="'vpp4dc'.*fake-sgm"):
        assert "bm" in {r.name for r in plugins.list_matchers()}
    with pytest.raises(PluginError, match="(fake-sgm.*'vpp4dc'|'vpp4dc'.*fake-sgm).*the core has its own 'sgm': uninstall 'fake-sgm'"):
        plugins.create_matcher("sgm")


def test_unknown_name_lists_what_is_installed():
    plugins.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(UnknownNameError, match="no matcher named 'nonexistent'.*installed: .*sgm"):
            plugins.create_matcher("nonexistent")
        with pytest.raises(UnknownNameError, match="no pattern named 'zigzag'"):
            plugins.create_pattern("zigzag")


def test_core_does_not_import_plugins_or_heavy_frameworks():
    import subprocess
    import sys

    code = (
        "import sys, vpp4dc, vpp4dc.completion.pipeline, vpp4dc.matching.registry\n"
        "bad = [m for m in ('torch', 'onnxruntime', 'skimage', 'vpp4dc.matching.opencv_matchers') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_core_imports_with_torch_and_onnxruntime_blocked(tmp_path):
    import subprocess
    import sys

    blocker = tmp_path / "blocker"
    blocker.mkdir()
    for name in ("torch", "onnxruntime"):
        (blocker / f"{name}.py").write_text(f"raise ImportError('{name} is blocked in this test')\n")
    code = "import vpp4dc, vpp4dc.cli, vpp4dc.completion.pipeline; vpp4dc.matching.registry.list_matchers()\n"
    env = {"PYTHONPATH": str(blocker)}
    import os

    subprocess.run([sys.executable, "-c", "import vpp4dc.matching.registry;" + code], check=True, env={**os.environ, **env})


# --------------------------------------------------------------------------- typed, checked factories

MISNAMED_MATCHER = FAKE_MATCHER.replace('MatcherInfo(name="{name}"', 'MatcherInfo(name="other-name"')

NOT_A_MATCHER = '''
import vpp4dc


@vpp4dc.hookimpl
def register_matchers(register):
    register("notamatcher", lambda **o: object())


@vpp4dc.hookimpl
def register_patterns(register):
    register("notapattern", lambda **o: "a string")


@vpp4dc.hookimpl
def register_baselines(register):
    register("notabaseline", lambda **o: 42)
'''


def test_create_matcher_returns_a_stereo_matcher_named_as_registered(site):
    from vpp4dc.matching.matcher import StereoMatcher

    make_dist(site, "fake-vpp4dc-const", "fake_const_plugin", FAKE_MATCHER.format(name="const"))
    m = plugins.create_matcher("const")
    assert isinstance(m, StereoMatcher) and m.info.name == "const"


def test_a_matcher_whose_info_name_differs_from_its_registered_name_is_an_error_naming_both(site):
    make_dist(site, "fake-misnamed", "fake_misnamed_plugin", MISNAMED_MATCHER.format(name="registered-name"))
    with pytest.raises(PluginError, match=r"'registered-name'.*fake-misnamed.*'other-name'"):
        plugins.create_matcher("registered-name")


def test_factories_refuse_objects_of_the_wrong_kind_naming_the_plugin(site):
    make_dist(site, "fake-wrong-kinds", "fake_wrong_kinds_plugin", NOT_A_MATCHER)
    with pytest.raises(PluginError, match=r"matcher 'notamatcher'.*fake-wrong-kinds.*not a StereoMatcher"):
        plugins.create_matcher("notamatcher")
    with pytest.raises(PluginError, match=r"pattern 'notapattern'.*fake-wrong-kinds.*str.*Pattern"):
        plugins.create_pattern("notapattern")
    with pytest.raises(PluginError, match=r"baseline 'notabaseline'.*fake-wrong-kinds.*int.*Baseline"):
        plugins.create_baseline("notabaseline")


def test_core_factories_return_their_protocols():
    from vpp4dc.completion.baselines import Baseline
    from vpp4dc.projection.pattern import Pattern

    plugins.reset()
    assert isinstance(plugins.create_pattern("random"), Pattern)
    assert isinstance(plugins.create_baseline("nearest"), Baseline)
    assert plugins.create_matcher("sgm").info.name == "sgm"


WRONG_PARTS = '''
import vpp4dc


@vpp4dc.hookimpl
def register_patterns(register):
    register("not-a-pattern", lambda **kw: object())


@vpp4dc.hookimpl
def register_baselines(register):
    register("not-a-baseline", lambda **kw: 42)
'''


def test_a_factory_returning_no_pattern_or_baseline_is_a_plugin_error_naming_it(site):
    make_dist(site, "fake-wrong-parts", "fake_wrong_parts", WRONG_PARTS)
    with pytest.raises(PluginError, match=r"fake-wrong-parts.*object, which is not a vpp4dc\.projection\.pattern\.Pattern"):
        plugins.create_pattern("not-a-pattern")
    with pytest.raises(PluginError, match=r"fake-wrong-parts.*int, which is not a vpp4dc\.completion\.baselines\.Baseline"):
        plugins.create_baseline("not-a-baseline")
    assert plugins.create_pattern("random") is not None  # the core's own still build
