"""Plugin hook specifications (pluggy), in the style of simonw/llm's ``hookspecs.py``.

A plugin is a module listed under the ``vpp4dc`` entry-point group of its distribution:

```text
[project.entry-points.vpp4dc]
mymatcher = "vpp4dc_mymatcher"
```

and implements any of these hooks with ``@vpp4dc.hookimpl``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("vpp4dc")
hookimpl = pluggy.HookimplMarker("vpp4dc")

#: ``register(name, factory, *, description=None)``: ``factory(**options)`` builds the object.
Register = Callable[..., None]


@hookspec
def register_matchers(register: Register) -> None:
    """Register stereo matchers: call ``register("name", Factory)`` once per matcher.

    ``Factory(**options)`` must return an object implementing
    [`vpp4dc.matching.matcher.StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher] whose ``info.name`` is ``"name"`` (the
    registered name is the matcher's name; [`vpp4dc.matching.registry.create_matcher`][vpp4dc.matching.registry.create_matcher]
    raises [`PluginError`][vpp4dc.errors.PluginError] naming both when they differ).
    """


@hookspec
def register_patterns(register: Register) -> None:
    """Register virtual patterns: ``register("name", Factory)``; ``Factory(**options)`` returns a
    [`vpp4dc.projection.pattern.Pattern`][vpp4dc.projection.pattern.Pattern]."""


@hookspec
def register_baselines(register: Register) -> None:
    """Register learning-free completion baselines: ``register("name", Factory)``;
    ``Factory(**options)`` returns a [`vpp4dc.completion.baselines.Baseline`][vpp4dc.completion.baselines.Baseline]."""


@hookspec
def register_commands(subparsers: Any) -> None:
    """Add sub-commands to the ``vpp4dc`` CLI.

    ``subparsers`` is the ``argparse`` sub-parser action; set ``func=callable(args) -> int``
    with ``parser.set_defaults(func=...)``.
    """
