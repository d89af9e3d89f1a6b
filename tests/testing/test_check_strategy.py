"""The strategy contract suite (semal_plugin.testing.StrategySuite): every installed strategy passes
every check, and strategies that break one promise fail that check by name."""

from __future__ import annotations

import numpy as np
import pytest

from semal_plugin import PoolStats, Strategy, unlabelled_budget
from semal_plugin.cli.main import main
from semal_plugin.plugins import STRATEGY_GROUP, available
from semal_plugin.testing import StrategySuite, check_strategy

ALL = sorted(available(STRATEGY_GROUP))
CASES = [(name, check) for name in ALL for check in StrategySuite(name).checks()]


@pytest.mark.parametrize("name, check", CASES, ids=[f"{n}-{c}" for n, c in CASES])
def test_strategy_contract(name, check):
    result = StrategySuite(name).run(check)
    assert result.name == check
    assert result.passed, f"{name}: {check}: {result.message}"


def test_every_strategy_gets_every_check():
    assert set(ALL) >= {"random", "entropy", "coreset", "viewal", "maxmin"}
    assert all(StrategySuite(n).checks() == list(StrategySuite.CHECKS) for n in ALL)


class _Base(Strategy):
    needs = frozenset({"entropy"})

    def select(self, pool: PoolStats, k: int, rng: np.random.Generator) -> np.ndarray:
        ids, k = unlabelled_budget(pool, k)
        if pool.entropy is None:
            raise ValueError("needs entropy")
        return self.pick(pool, ids, k, rng)


class ReturnsLabelled(_Base):
    name = "returns_labelled"

    def pick(self, pool, ids, k, rng):  # the first k regions, labelled or not
        return np.arange(k, dtype=np.int64)


class ReturnsDuplicate(_Base):
    name = "returns_duplicate"

    def pick(self, pool, ids, k, rng):  # the right count, but the first id twice
        return np.concatenate([ids[: k - 1], ids[:1]]) if k > 1 else ids[:k]


class IgnoresRng(_Base):
    name = "ignores_rng"

    def pick(self, pool, ids, k, rng):  # draws from numpy's global generator instead of rng
        return np.random.choice(ids, size=k, replace=False)


class UnknownNeed(_Base):
    name = "unknown_need"
    needs = frozenset({"entropy", "depth_variance"})

    def pick(self, pool, ids, k, rng):
        return ids[:k]


class SilentWithoutNeed(Strategy):
    name = "silent_without_need"
    needs = frozenset({"features"})

    def select(self, pool, k, rng):  # never reads the features it declared
        ids, k = unlabelled_budget(pool, k)
        return ids[:k]


class FloatIds(_Base):
    name = "float_ids"

    def pick(self, pool, ids, k, rng):
        return ids[:k].astype(np.float64)


def failed(cls) -> set[str]:
    return {r.name for r in check_strategy(cls) if not r.passed}


@pytest.mark.parametrize("cls, checks", [
    (ReturnsLabelled, {"returns_only_unlabelled_ids"}),
    (ReturnsDuplicate, {"returns_distinct_ids", "selects_from_an_empty_labelled_set"}),
    (IgnoresRng, {"same_rng_state_same_ids"}),
    (UnknownNeed, {"needs_are_pool_fields"}),
    (SilentWithoutNeed, {"a_missing_need_is_a_value_error"}),
    (FloatIds, {"returns_integer_ids"}),
], ids=lambda v: v.__name__ if isinstance(v, type) else "")
def test_a_broken_promise_fails_its_check(cls, checks):
    assert failed(cls) == checks


def test_messages_say_what_broke():
    by_name = {r.name: r for r in check_strategy(ReturnsLabelled)}
    assert "returned labelled regions" in by_name["returns_only_unlabelled_ids"].message
    assert by_name["returns_min_k_ids"].passed and by_name["returns_min_k_ids"].message  # what was checked


def test_a_class_that_is_not_a_strategy_fails_to_load():
    results = check_strategy(dict)
    assert [(r.name, r.passed) for r in results] == [("loads_under_its_name", False)]


def test_check_strategy_command_prints_a_line_per_check(capsys):
    with pytest.raises(SystemExit) as e:
        main(["check-strategy", "entropy"])
    assert e.value.code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split(":")[0] for line in lines[:-1]] == [f"PASS {c}" for c in StrategySuite.CHECKS]
    assert lines[-1] == f"entropy: {len(StrategySuite.CHECKS)} of {len(StrategySuite.CHECKS)} checks passed"
