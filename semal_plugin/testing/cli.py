"""`semal-plugin check-adapter MODEL` and `check-strategy NAME`: the contract suites from a shell
(docs/extending.md#checking-a-plugin). cli/main.py embeds these commands."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import tyro
from rich.console import Console

from ..errors import InputError


@dataclass
class CheckAdapter:
    """Run the adapter contract suite on an installed adapter (docs/extending.md#checking-a-plugin):
    one line per check; exit 0 when all pass, 1 when one fails."""

    model: Annotated[tyro.conf.Positional[str], tyro.conf.arg(metavar="MODEL")]
    """the adapter's entry-point name (group semal_plugin.adapters)"""
    preset: str | None = None
    """the preset the checks fit (default: tiny, else the adapter's first)"""
    device: str = "cpu"
    """where the fields are created: cpu, cuda, cuda:N or auto"""


@dataclass
class CheckStrategy:
    """Run the strategy contract suite on an installed strategy (docs/extending.md#checking-a-plugin):
    one line per check; exit 0 when all pass, 1 when one fails."""

    name: Annotated[tyro.conf.Positional[str], tyro.conf.arg(metavar="NAME")]
    """the strategy's entry-point name (group semal_plugin.strategies)"""


def check_plugin(cmd, console: Console) -> int:
    """check-adapter / check-strategy: one line per check of the contract suite (semal_plugin.testing);
    0 when every check passes, 1 when one fails. A name that is not installed is bad input."""
    from rich.text import Text

    from semal_plugin.plugins import ADAPTER_GROUP, STRATEGY_GROUP, available
    from semal_plugin.testing import AdapterSuite, StrategySuite

    adapter = isinstance(cmd, CheckAdapter)
    group, name = (ADAPTER_GROUP, cmd.model) if adapter else (STRATEGY_GROUP, cmd.name)
    have = available(group)
    if name not in have:
        what = "model" if adapter else "strategy"
        raise InputError(f"unknown {what} '{name}': available are {', '.join(sorted(have)) or 'none'}")
    if adapter:
        from semal_plugin.field import resolve_device

        suite = AdapterSuite(name, device=str(resolve_device(cmd.device)), preset=cmd.preset)
        if cmd.preset is not None and suite.cls is not None:
            suite.cls.preset(cmd.preset)  # an unknown preset is bad input, not a failed check
    else:
        suite = StrategySuite(name)
    failed = 0
    for check in suite.checks():
        r = suite.run(check)
        failed += not r.passed
        mark = ("PASS", "green") if r.passed else ("FAIL", "bold red")
        console.print(Text.assemble(mark, f" {r.name}: ", r.message), soft_wrap=True)
    total = len(suite.checks())
    console.print(f"{name}: {total - failed} of {total} checks passed", soft_wrap=True, markup=False)
    return 1 if failed else 0
