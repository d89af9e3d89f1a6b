"""What every contract check returns, and how one runs (docs/extending.md#checking-a-plugin)."""

from __future__ import annotations

from typing import Callable, NamedTuple


class CheckResult(NamedTuple):
    """One check of a contract suite: its name, whether it passed, and what it found (on failure,
    the broken promise; on success, what was checked)."""

    name: str
    passed: bool
    message: str


class CheckFailed(AssertionError):
    """A broken promise of the contract (raised by `expect`; kept under `python -O`, unlike assert)."""


def expect(condition: object, message: str) -> None:
    if not condition:
        raise CheckFailed(message)


def run_check(name: str, check: Callable[[], object], about: str) -> CheckResult:
    """Run one check: any exception fails it, with its type and message (a traceback is the
    author's to take: call the check under pytest, docs/extending.md#checking-a-plugin)."""
    try:
        check()
    except CheckFailed as e:
        return CheckResult(name, False, str(e))
    except Exception as e:  # noqa: BLE001 - whatever the plugin raises fails the check, by name
        return CheckResult(name, False, f"{type(e).__name__}: {e}")
    return CheckResult(name, True, about)
