"""The plugin registry: matchers and patterns found through pluggy and the ``vpp4dc`` entry points.

Plugins are modules named in the ``vpp4dc`` entry-point group of an installed
distribution (as with pytest and simonw/llm); the core's own matchers (``sgm``, ``bm``),
patterns and baselines are registered the same way, by [`vpp4dc.matching.default_plugins`][vpp4dc.matching.default_plugins]
through the core distribution's own entry point ``core``. Loading is lazy: nothing is imported until a
registry function is first called.

* A plugin that fails to import, or whose hook raises, is reported by
  [`broken_plugins`][vpp4dc.matching.registry.broken_plugins] (name, distribution, error) and skipped with a warning; set the
  environment variable ``VPP4DC_STRICT_PLUGINS=1`` to make that an error.
* A plugin raising ``KeyboardInterrupt`` while it is imported or registers is reported and
  skipped like any other broken plugin; a real Ctrl-C (SIGINT) during loading still stops
  the program.
* Two distributions registering the same matcher or pattern name: that name is refused
  ([`create_matcher`][vpp4dc.matching.registry.create_matcher] raises a [`PluginError`][vpp4dc.errors.PluginError] naming both) with a warning at load,
  every other name keeps working; ``VPP4DC_STRICT_PLUGINS=1`` makes it an error at load.
* A plugin's sub-command named like an existing one is skipped with a warning
  ([`register_plugin_commands`][vpp4dc.matching.registry.register_plugin_commands]).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib.metadata as metadata
import inspect
import os
import re
import sys
import signal
import threading
import traceback
import warnings
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, cast

import attrs
import pluggy

from vpp4dc.errors import PluginError, UnknownNameError, UnknownOptionError
from vpp4dc.matching import hookspecs
from vpp4dc.matching.matcher import MatcherInfo, StereoMatcher
from vpp4dc.projection.pattern import Pattern

if TYPE_CHECKING:  # completion is a later stage than matching: imported where used
    from vpp4dc.completion.baselines import Baseline

ENTRY_POINT_GROUP = "vpp4dc"
STRICT_ENV = "VPP4DC_STRICT_PLUGINS"
CORE_DISTRIBUTION = "vpp4dc"
#: the core's own plugin: entry point ``core = "vpp4dc.matching.default_plugins"`` of distribution vpp4dc
CORE_PLUGIN = "core"
CORE_MODULE = "vpp4dc.matching.default_plugins"


@attrs.frozen
class Registration:
    """One registered matcher or pattern.

    Attributes:
        kind: ``"matcher"``, ``"pattern"`` or ``"baseline"``.
        name: the name users pass to [`create_matcher`][vpp4dc.matching.registry.create_matcher] / [`create_pattern`][vpp4dc.matching.registry.create_pattern].
        factory: ``factory(**options)`` builds the object.
        plugin: the plugin (entry-point) name that registered it.
        distribution: the installed distribution that provides it.
        version: that distribution's version.
        description: one line for people.
    """

    kind: str
    name: str
    factory: Callable[..., Any]
    plugin: str
    distribution: str
    version: str
    description: str


@attrs.frozen
class BrokenPlugin:
    """A plugin that could not be loaded (or whose hook raised)."""

    plugin: str
    distribution: str
    version: str
    error: str
    traceback: str


@attrs.define
class _Registry:
    manager: pluggy.PluginManager
    matchers: dict[str, Registration]
    patterns: dict[str, Registration]
    baselines: dict[str, Registration]
    broken: list[BrokenPlugin]
    plugins: list[dict[str, str]]
    conflicts: dict[tuple[str, str], str] = attrs.field(factory=dict)


_lock = threading.Lock()
_registry: _Registry | None = None


def _strict() -> bool:
    return os.environ.get(STRICT_ENV, "").strip().lower() in ("1", "true", "yes", "on")


#: the longest description `summary_line` keeps whole (characters); longer ones end at a word, with "..."
DESCRIPTION_LIMIT = 200


def summary_line(text: str | None, limit: int = DESCRIPTION_LIMIT) -> str:
    """The one-line description of a factory's docstring, as ``vpp4dc plugins`` shows it.

    The first sentence of the first paragraph, its lines joined (a docstring's first sentence
    often wraps onto a second line, which used to be cut off mid-sentence); the whole first
    paragraph when it has no sentence end. Longer than ``limit`` characters, it is cut at the
    last word end before the limit and ends with ``...``.
    """
    paragraph = re.split(r"\n\s*\n", (text or "").strip(), maxsplit=1)[0]
    flat = " ".join(paragraph.split())
    sentence = flat
    for end in re.finditer(r"[.!?](?=\s+[A-Z]|$)", flat):  # "Xu et al. 2023" and "e.g. SGM" go on
        if re.search(r"(?:^|\s)(?:et al|e\.g|i\.e|etc|cf|vs|approx|fig|eq|tab)$", flat[: end.start()], re.I):
            continue
        sentence = flat[: end.end()]
        break
    if len(sentence) <= limit:
        return sentence
    cut = sentence[: limit - 2]
    space = cut.rfind(" ")
    return (cut[:space] if space > 0 else cut).rstrip(" ,;:-(") + "..."


def _report(reg: _Registry, plugin: str, dist: str, version: str, exc: BaseException, where: str) -> None:
    broken = BrokenPlugin(
        plugin=plugin,
        distribution=dist,
        version=version,
        error=f"{where}: {type(exc).__name__}: {exc}",
        traceback="".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
    )
    if _strict():
        raise PluginError(
            f"plugin {plugin!r} from distribution {dist!r} failed ({broken.error}); "
            f"unset {STRICT_ENV} to skip broken plugins with a warning"
        ) from exc
    reg.broken.append(broken)
    warnings.warn(
        f"vpp4dc: skipping plugin {plugin!r} from distribution {dist!r}: {broken.error}",
        RuntimeWarning,
        stacklevel=4,
    )


@contextlib.contextmanager
def _real_interrupts() -> Iterator[list[int]]:
    """Record real SIGINTs (Ctrl-C) while plugins load, so that a ``KeyboardInterrupt`` a plugin
    raises itself can be told from one the user sent (the first is reported as a broken plugin,
    the second re-raised). Outside the main thread nothing can be recorded: the list stays empty."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum: int, frame: Any) -> None:
        received.append(signum)
        if callable(previous):
            previous(signum, frame)
        elif previous != signal.SIG_IGN:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield received
    finally:
        signal.signal(signal.SIGINT, previous)


def _make_register(
    kind: str, staged: dict[str, Registration], plugin: str, dist: str, version: str
) -> Callable[..., None]:
    """The ``register`` callable handed to one plugin's hook; it records into ``staged``."""

    def register(name: str, factory: Callable[..., Any], *, description: str | None = None) -> None:
        if not isinstance(name, str) or not name:
            raise PluginError(f"{kind} names must be non-empty strings, got {name!r}")
        if not callable(factory):
            raise PluginError(f"{kind} {name!r}: factory {factory!r} is not callable")
        if name in staged:
            raise PluginError(f"{kind} {name!r} is registered twice by distribution {dist!r}")
        desc = " ".join(description.split()) if isinstance(description, str) else summary_line(getattr(factory, "__doc__", ""))
        staged[name] = Registration(kind, name, factory, plugin, dist, version, desc)

    return register


def _collect(reg: _Registry, kind: str, hook_name: str, table: dict[str, Registration], info: dict[str, tuple[str, str]]) -> None:
    hook = getattr(reg.manager.hook, hook_name)
    for impl in reversed(hook.get_hookimpls()):  # registration order
        plugin = impl.plugin_name
        dist, version = info.get(plugin, ("unknown", ""))
        staged: dict[str, Registration] = {}
        register = _make_register(kind, staged, plugin, dist, version)
        with _real_interrupts() as real:
            try:
                impl.function(register=register)
            except (Exception, SystemExit, KeyboardInterrupt) as exc:  # a plugin's bug must not take the others down
                if isinstance(exc, KeyboardInterrupt) and real:
                    raise  # the user's Ctrl-C
                _report(reg, plugin, dist, version, exc, f"{hook_name} raised")
                continue
        for name, entry in staged.items():
            if (kind, name) in reg.conflicts:
                reg.conflicts[(kind, name)] += f"; also registered by {dist!r} (plugin {plugin!r})"
            elif name in table:
                _conflict(reg, table.pop(name), entry)
            else:
                table[name] = entry


def _conflict(reg: _Registry, first: Registration, second: Registration) -> None:
    """Refuse a name two distributions register (both entries are dropped); a warning, or a
    [`PluginError`][vpp4dc.errors.PluginError] in strict mode."""
    pair = (first.distribution, second.distribution)
    foreign = second.distribution if first.distribution == CORE_DISTRIBUTION else first.distribution
    message = (f"{first.kind} name {first.name!r} is registered by two distributions: "
               f"{first.distribution!r} (plugin {first.plugin!r}) and {second.distribution!r} "
               f"(plugin {second.plugin!r}); "
               + (f"the core has its own {first.name!r}: uninstall {foreign!r}"
                  if CORE_DISTRIBUTION in pair else "uninstall one of them"))
    if _strict():
        raise PluginError(message)
    reg.conflicts[(first.kind, first.name)] = message
    warnings.warn(f"vpp4dc: {message}; {first.kind} {first.name!r} is unavailable until then, the other "
                  f"{first.kind}s work", RuntimeWarning, stacklevel=5)


def _register_core_directly(reg: _Registry, info: dict[str, tuple[str, str]]) -> None:
    """Fallback for a source checkout whose metadata lacks the core's entry point: register
    [`vpp4dc.matching.default_plugins`][vpp4dc.matching.default_plugins] directly (with a warning), so the core keeps its own
    matchers, patterns and baselines."""
    from vpp4dc import __version__
    from vpp4dc.matching import default_plugins

    warnings.warn(
        f"vpp4dc: the core's entry point ({ENTRY_POINT_GROUP!r} group: {CORE_PLUGIN} = {CORE_MODULE!r}) "
        "is not installed (or a stale vpp4dc.egg-info on sys.path hides it), so the core's plugin is "
        "registered directly; `pip install -e .` in the source tree installs it",
        RuntimeWarning,
        stacklevel=4,
    )
    reg.manager.register(default_plugins, name=CORE_PLUGIN)
    info[CORE_PLUGIN] = (CORE_DISTRIBUTION, __version__)
    reg.plugins.append({"plugin": CORE_PLUGIN, "distribution": CORE_DISTRIBUTION, "version": __version__,
                        "note": "registered directly: the core's entry point is not installed"})


def _load() -> _Registry:
    pm = pluggy.PluginManager(ENTRY_POINT_GROUP)
    pm.add_hookspecs(hookspecs)
    reg = _Registry(manager=pm, matchers={}, patterns={}, baselines={}, broken=[], plugins=[])
    info: dict[str, tuple[str, str]] = {}
    # the core's own plugin (its entry point) first, then the others by name
    eps = sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: (e.value != CORE_MODULE, e.name, e.value))
    if not any(ep.value == CORE_MODULE for ep in eps):
        _register_core_directly(reg, info)
    seen: set[str] = set()
    for ep in eps:
        dist = ep.dist.name if ep.dist is not None else "unknown"
        version = ep.dist.version if ep.dist is not None else ""
        key = f"{dist}:{ep.name}"
        if key in seen:  # the same distribution found twice on sys.path
            continue
        seen.add(key)
        with _real_interrupts() as real:
            try:
                module = ep.load()
                pm.register(module, name=ep.name)
            except (Exception, SystemExit, KeyboardInterrupt) as exc:  # SystemExit: sys.exit() at import
                if isinstance(exc, KeyboardInterrupt) and real:
                    raise  # the user's Ctrl-C, not the plugin's
                _report(reg, ep.name, dist, version, exc, f"import of {ep.value!r} failed")
                continue
        info[ep.name] = (dist, version)
        reg.plugins.append({"plugin": ep.name, "distribution": dist, "version": version})
    _collect(reg, "matcher", "register_matchers", reg.matchers, info)
    _collect(reg, "pattern", "register_patterns", reg.patterns, info)
    _collect(reg, "baseline", "register_baselines", reg.baselines, info)
    return reg


def get_registry() -> _Registry:
    """The loaded registry (loads plugins on first use)."""
    global _registry
    with _lock:
        if _registry is None:
            _registry = _load()
        return _registry


def reset() -> None:
    """Forget loaded plugins; the next call reloads them (for tests and long-lived sessions)."""
    global _registry
    with _lock:
        _registry = None


def get_plugin_manager() -> pluggy.PluginManager:
    """The pluggy plugin manager (for the CLI hook and for plugin authors' tests)."""
    return get_registry().manager


def list_matchers() -> list[Registration]:
    """Every registered matcher, sorted by name."""
    return sorted(get_registry().matchers.values(), key=lambda r: r.name)


def list_patterns() -> list[Registration]:
    """Every registered pattern, sorted by name."""
    return sorted(get_registry().patterns.values(), key=lambda r: r.name)


def list_baselines() -> list[Registration]:
    """Every registered learning-free baseline, sorted by name."""
    return sorted(get_registry().baselines.values(), key=lambda r: r.name)


def broken_plugins() -> list[BrokenPlugin]:
    """Plugins that failed to load, with their errors."""
    return list(get_registry().broken)


def _lookup(table: dict[str, Registration], kind: str, name: str) -> Registration:
    conflict = get_registry().conflicts.get((kind, name))
    if conflict is not None:
        raise PluginError(conflict)
    if name not in table:
        known = ", ".join(sorted(table)) or "none"
        hint = ""
        broken = broken_plugins()
        if broken:
            hint = "; broken plugins: " + ", ".join(f"{b.plugin} ({b.distribution}): {b.error}" for b in broken)
        raise UnknownNameError(f"no {kind} named {name!r} is installed (installed: {known}){hint}")
    return table[name]


def _who(entry: Registration) -> str:
    return f"{entry.kind} {entry.name!r} (plugin {entry.plugin!r} from distribution {entry.distribution!r})"


def _checked_matcher(entry: Registration, built: object) -> StereoMatcher:
    """What a matcher factory returned, checked against the protocol and the registered name."""
    info = getattr(built, "info", None)
    if not isinstance(info, MatcherInfo) or not callable(getattr(built, "compute", None)):
        raise PluginError(
            f"{_who(entry)}: the factory returned {type(built).__name__}, which is not a StereoMatcher "
            "(it needs an info attribute holding a vpp4dc.matching.matcher.MatcherInfo and a compute method)"
        )
    if info.name != entry.name:
        raise PluginError(
            f"{_who(entry)}: the matcher's info.name is {info.name!r} but it is registered as {entry.name!r}; "
            "the registered name is the matcher's name: set MatcherInfo(name=...) to it"
        )
    return cast(StereoMatcher, built)  # checked above: info and compute are there


def _checked_part(entry: Registration, built: object, protocol: Any) -> Any:
    """``built`` if it satisfies the runtime-checkable ``protocol``, else a [`PluginError`][vpp4dc.errors.PluginError]
    naming the plugin that registered ``entry``."""
    if not isinstance(built, protocol):
        raise PluginError(f"{_who(entry)}: the factory returned {type(built).__name__}, which is not a "
                          f"{protocol.__module__}.{protocol.__qualname__}")
    return built


_UNEXPECTED = re.compile(r"(\w+)\.__init__\(\) got an unexpected keyword argument '(\w+)'")


def _keywords(func: Callable[..., Any]) -> tuple[list[str], bool]:
    """``(named keyword parameters, takes **kwargs)`` of ``func`` (a class: its ``__init__``)."""
    try:
        params = inspect.signature(func).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: nothing is known
        return [], True
    names = [p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self"]
    return names, any(p.kind is p.VAR_KEYWORD for p in params)


def _forwarded_to(entry: Registration, exc: TypeError) -> list[str] | None:
    """The options of the class a ``**options`` factory forwarded to, read from the
    ``Class.__init__() got an unexpected keyword argument`` message: the class is looked up in
    the modules of the factory's own top-level package (imported by the failed call)."""
    match = _UNEXPECTED.search(str(exc))
    if match is None:
        return None
    root = (getattr(entry.factory, "__module__", None) or "").partition(".")[0]
    for module_name, module in list(sys.modules.items()):
        if module_name.partition(".")[0] == root and isinstance(getattr(module, match.group(1), None), type):
            return _keywords(getattr(module, match.group(1)))[0]
    return None


def _unknown_option(entry: Registration, unknown: list[str], valid: list[str] | None) -> UnknownOptionError:
    """The error for ``unknown`` options of ``entry``, listing the ``valid`` ones."""
    words = []
    for option in unknown:
        close = difflib.get_close_matches(option, valid or [], n=1)
        words.append(f"{option!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    listed = ", ".join(sorted(valid)) if valid else "none"
    return UnknownOptionError(f"{_who(entry)}: unknown option{'s' if len(unknown) > 1 else ''} {', '.join(words)}; "
                              f"valid options: {listed}")


def _build(entry: Registration, options: dict[str, Any]) -> Any:
    """``entry.factory(**options)``; an option the factory does not take is an
    [`UnknownOptionError`][vpp4dc.errors.UnknownOptionError] listing the valid ones (checked before the call when the factory
    names its options, read from the class it forwards them to otherwise)."""
    names, var_keyword = _keywords(entry.factory)
    if not var_keyword:
        unknown = sorted(set(options) - set(names))
        if unknown:
            raise _unknown_option(entry, unknown, names)
    try:
        return entry.factory(**options)
    except TypeError as exc:
        match = _UNEXPECTED.search(str(exc)) or re.search(r"unexpected keyword argument '(\w+)'", str(exc))
        option = match.group(match.lastindex or 1) if match else None
        if option is None or option not in options:  # a bug in the factory, not the caller's option
            raise
        forwarded = _forwarded_to(entry, exc)
        valid = sorted(set(names) | set(forwarded)) if forwarded is not None else None
        raise _unknown_option(entry, [option], valid) from None


def create_matcher(name: str, **options: Any) -> StereoMatcher:
    """Build the matcher registered as ``name`` with ``options``.

    The registered name is the single source of a matcher's name: the matcher's
    ``info.name`` must equal it.

    Raises:
        UnknownNameError: no installed plugin registers ``name``.
        PluginError: the factory returned something that is not a
            [`StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher] (no ``info`` MatcherInfo or no
            ``compute``), or one whose ``info.name`` differs from ``name`` (the message names
            the plugin, its distribution and both names).
        UnknownOptionError: an option the matcher does not take (the message lists the valid
            ones; also a ``TypeError``).
        TypeError / ValueError: bad option values (from the matcher itself).
    """
    entry = _lookup(get_registry().matchers, "matcher", name)
    return _checked_matcher(entry, _build(entry, options))


def create_pattern(name: str, **options: Any) -> Pattern:
    """Build the pattern registered as ``name`` with ``options``.

    Raises:
        UnknownNameError: no installed plugin registers ``name``.
        PluginError: the factory returned something that is not a
            [`Pattern`][vpp4dc.projection.pattern.Pattern] (names the plugin).
        UnknownOptionError: an option it does not take (the message lists the valid ones).
    """
    entry = _lookup(get_registry().patterns, "pattern", name)
    return _checked_part(entry, _build(entry, options), Pattern)


def create_baseline(name: str, **options: Any) -> Baseline:
    """Build the baseline registered as ``name`` (``nearest``, ``linear``, ``ip_basic``, ...).

    Raises:
        UnknownNameError: no installed plugin registers ``name``.
        PluginError: the factory returned something that is not a
            [`Baseline`][vpp4dc.completion.baselines.Baseline] (names the plugin).
        UnknownOptionError: an option it does not take (the message lists the valid ones).
    """
    from vpp4dc.completion.baselines import Baseline

    entry = _lookup(get_registry().baselines, "baseline", name)
    return _checked_part(entry, _build(entry, options), Baseline)


def matcher_origin(name: str) -> str | None:
    """The distribution that registers matcher ``name``, or None (also when the registry is broken)."""
    try:
        entry = get_registry().matchers.get(name)
    except PluginError:
        return None
    return entry.distribution if entry else None


def report() -> dict[str, Any]:
    """A JSON-serialisable description of every plugin, matcher, pattern and broken plugin."""
    reg = get_registry()

    def entries(table: dict[str, Registration]) -> list[dict[str, str]]:
        return [
            {"name": r.name, "distribution": r.distribution, "version": r.version, "plugin": r.plugin, "description": r.description}
            for r in sorted(table.values(), key=lambda r: r.name)
        ]

    return {
        "plugins": list(reg.plugins),
        "matchers": entries(reg.matchers),
        "patterns": entries(reg.patterns),
        "baselines": entries(reg.baselines),
        "broken": [
            {"plugin": b.plugin, "distribution": b.distribution, "version": b.version, "error": b.error}
            for b in reg.broken
        ],
    }


class _CommandGuard:
    """The sub-parser action handed to one plugin's ``register_commands``: ``add_parser`` of a
    name (or alias) that exists already gives a detached parser (the command is skipped with a
    warning) instead of argparse's conflict error, which would break every command."""

    def __init__(self, subparsers: Any, plugin: str, dist: str) -> None:
        self._subparsers = subparsers
        self._plugin = plugin
        self._dist = dist

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        taken = [n for n in (name, *kwargs.get("aliases", ())) if n in self._subparsers.choices]
        if taken:
            warnings.warn(f"vpp4dc: plugin {self._plugin!r} from distribution {self._dist!r} adds a sub-command "
                          f"{taken[0]!r}, which exists already: the plugin's command is skipped", RuntimeWarning,
                          stacklevel=2)
            return argparse.ArgumentParser(prog=f"vpp4dc {name} (skipped)", add_help=False)
        parser: argparse.ArgumentParser = self._subparsers.add_parser(name, **kwargs)
        return parser

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._subparsers, attr)


def register_plugin_commands(subparsers: Any) -> None:
    """Let every plugin add its sub-commands to ``subparsers`` (the CLI's sub-parser action),
    one plugin at a time: a plugin whose hook raises is reported ([`broken_plugins`][vpp4dc.matching.registry.broken_plugins]) and
    skipped, a command named like an existing one is skipped with a warning; the core's
    commands and the other plugins' keep working."""
    reg = get_registry()
    info = {p["plugin"]: (p["distribution"], p.get("version", "")) for p in reg.plugins}
    for impl in reversed(reg.manager.hook.register_commands.get_hookimpls()):
        dist, version = info.get(impl.plugin_name, ("unknown", ""))
        with _real_interrupts() as real:
            try:
                impl.function(subparsers=_CommandGuard(subparsers, impl.plugin_name, dist))
            except (Exception, SystemExit, KeyboardInterrupt) as exc:
                if isinstance(exc, KeyboardInterrupt) and real:
                    raise
                _report(reg, impl.plugin_name, dist, version, exc, "register_commands raised")
