"""Opt-in pytest plugin: ``pytest -p vpp4dc.testing.pytest_plugin``.

* ``--vpp4dc-matcher NAME`` (repeatable) adds one test item per (matcher, check), named
  ``vpp4dc-check[NAME-check]``, to the session; ``--vpp4dc-matcher-options JSON`` gives the
  options for all of them (``--vpp4dc-options`` is its deprecated alias: it works, with a warning).
* The ``matcher_check`` fixture is [`vpp4dc.testing.check_matcher`][vpp4dc.testing.check_matcher] with ``on_fail="raise"``:

```text
def test_my_matcher(matcher_check):
    matcher_check(MyMatcher(), expected_failures={"odd_sizes": "needs /8 sizes"})
```
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from vpp4dc.testing import CHECKS, check_matcher, resolve_matcher, skip_reason


def pytest_addoption(parser: Any) -> None:
    group = parser.getgroup("vpp4dc")
    group.addoption("--vpp4dc-matcher", action="append", default=[], metavar="NAME",
                    help="run the vpp4dc matcher conformance kit on this registered matcher")
    group.addoption("--vpp4dc-matcher-options", default=None, metavar="JSON",
                    help="options (a JSON object) for the --vpp4dc-matcher matchers")
    group.addoption("--vpp4dc-options", default=None, metavar="JSON",
                    help="deprecated alias of --vpp4dc-matcher-options")


@pytest.fixture
def matcher_check():
    """``check_matcher`` raising ``AssertionError`` on any failure (keyword arguments pass through)."""

    def run(matcher_or_name: Any, **kwargs: Any):
        kwargs.setdefault("on_fail", "raise")
        return check_matcher(matcher_or_name, **kwargs)

    return run


class _CheckItem(pytest.Item):
    def __init__(self, *, name: str, parent: Any, matcher_name: str, options: dict, check: str) -> None:
        super().__init__(name=name, parent=parent)
        self.matcher_name, self.options, self.check = matcher_name, options, check

    def runtest(self) -> None:
        matcher, _ = resolve_matcher(self.matcher_name, self.options)
        why = skip_reason(self.check, matcher, self.matcher_name)
        if why is not None:
            pytest.skip(why)
        CHECKS[self.check](matcher, name=self.matcher_name, options=self.options)

    def repr_failure(self, excinfo: Any, style: Any = None) -> Any:
        if isinstance(excinfo.value, AssertionError):
            return f"{self.matcher_name}: {excinfo.value}"
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, None, f"vpp4dc-check[{self.matcher_name}-{self.check}]"


class _CheckCollector(pytest.Collector):
    def __init__(self, *, names: list[str], options: dict, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.names, self.options = names, options

    def collect(self):
        for n in self.names:
            for c in CHECKS:
                yield _CheckItem.from_parent(self, name=f"{n}-{c}", matcher_name=n, options=self.options, check=c)


def pytest_collection_modifyitems(session: Any, config: Any, items: list) -> None:
    names = config.getoption("--vpp4dc-matcher")
    if not names:
        return
    flag, text = "--vpp4dc-matcher-options", config.getoption("--vpp4dc-matcher-options")
    old = config.getoption("--vpp4dc-options")
    if old is not None:
        if text is not None:
            raise pytest.UsageError("give --vpp4dc-matcher-options only (--vpp4dc-options is its deprecated alias)")
        flag, text = "--vpp4dc-options", old
        config.issue_config_time_warning(
            FutureWarning("--vpp4dc-options is deprecated: use --vpp4dc-matcher-options"), stacklevel=2)
    try:
        options = json.loads(text) if text else {}
    except json.JSONDecodeError as exc:
        raise pytest.UsageError(f"{flag}: not valid JSON ({exc})") from None
    if not isinstance(options, dict):
        raise pytest.UsageError(f"{flag}: must be a JSON object")
    coll = _CheckCollector.from_parent(session, name="vpp4dc-check", names=list(names), options=options)
    items.extend(coll.collect())
