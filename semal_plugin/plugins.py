"""Entry-point plugins: adapters (group `semal_plugin.adapters`) and strategies
(`semal_plugin.strategies`). Built-ins register the same way as third parties
(docs/extending.md#installing-a-plugin), so one lookup serves both groups.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from .errors import InputError

ADAPTER_GROUP = "semal_plugin.adapters"
STRATEGY_GROUP = "semal_plugin.strategies"
_WHAT = {ADAPTER_GROUP: "model", STRATEGY_GROUP: "strategy"}


def available(group: str) -> dict[str, EntryPoint]:
    """Plugin name -> entry point of one group (nothing is imported)."""
    return {ep.name: ep for ep in entry_points(group=group)}


def load_plugin(group: str, name: str, base: type) -> type:
    """The class registered as `name` in `group`, checked to subclass `base`.

    A plugin that is not installed, fails to import, or is not a `base` is one InputError naming it;
    other plugins are untouched (each is imported only when asked for).
    """
    eps = available(group)
    what = _WHAT.get(group, "plugin")
    if name not in eps:
        raise InputError(f"unknown {what} '{name}': available are {', '.join(sorted(eps)) or 'none'}")
    try:
        cls = eps[name].load()
    except Exception as e:  # noqa: BLE001 - any error inside a third-party package
        raise InputError(f"{what} '{name}' ({eps[name].value}) failed to import: {type(e).__name__}: {e}") from None
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise InputError(f"{what} '{name}' ({eps[name].value}) is not a {base.__name__} subclass")
    return cls
