"""The strategy contract suite: `check_strategy(name_or_class)` (docs/extending.md#checking-a-plugin).

`select(pool, k, rng)` returns exactly min(k, #unlabelled) distinct unlabelled region ids as
integers, the same ids for the same rng state, nothing for k <= 0, a full selection from an empty
labelled set; `needs` is a subset of the PoolStats fields the loop can compute, and a strategy
given a pool without a field it needs raises ValueError naming it (docs/extending.md#writing-a-strategy).
Checked on seeded synthetic pools that carry every field (`synthetic_pool`).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..loop.stats import NEEDS, PoolStats, ViewStats
from ..plugins import STRATEGY_GROUP, load_plugin
from ..strategies.base import Strategy
from .core import CheckResult, expect, run_check


def synthetic_pool(n: int, rng: np.random.Generator, labelled_fraction: float = 0.2, feature_dim: int = 6,
                   views: bool = False) -> PoolStats:
    """A pool of n regions (10 a frame) with every PoolStats field filled from `rng`."""
    import scipy.sparse as sp

    labelled = rng.random(n) < labelled_fraction
    pool = PoolStats(
        frames=np.arange(n) // 10,
        sizes=rng.integers(20, 100, n),
        labelled=labelled,
        entropy=rng.random(n) * np.log(5),
        features=rng.standard_normal((n, feature_dim)).astype(np.float32),
        centroids=(rng.random((n, 3)) * [5, 4, 3]).astype(np.float32),
        # from its own generator: the draws of `rng` made after synthetic_pool stay as they were
        class_probs=np.random.default_rng(n).dirichlet(np.full(5, 0.5), n).astype(np.float32),
    )
    if views:
        ov = sp.random(n, n, density=0.05, random_state=int(rng.integers(1 << 30)), format="csr")
        ov.setdiag(0)
        ov.eliminate_zeros()
        pool.views = ViewStats(rng.random(n), rng.random(n), ov.tocsr())
    return pool


class StrategySuite:
    """The checks of one strategy (an entry-point name, or a Strategy subclass); see the module docstring."""

    CHECKS = (
        "loads_under_its_name", "needs_are_pool_fields", "returns_integer_ids", "returns_min_k_ids",
        "returns_distinct_ids", "returns_only_unlabelled_ids", "same_rng_state_same_ids", "k_of_zero_or_less_returns_nothing",
        "selects_from_an_empty_labelled_set", "a_missing_need_is_a_value_error",
    )
    KS = (1, 17, "all", "more")  # all: every unlabelled region; more: 5 beyond that

    def __init__(self, strategy: str | type[Strategy]):
        self.entry_name = strategy if isinstance(strategy, str) else None
        self.cls: type[Strategy] | None = None
        self.load_error = ""
        if isinstance(strategy, str):
            try:
                self.cls = load_plugin(STRATEGY_GROUP, strategy, Strategy)
            except InputError as e:
                self.load_error = str(e)
        else:
            self.cls = strategy
        self._pool: PoolStats | None = None

    def checks(self) -> list[str]:
        ok = self.cls is not None and isinstance(self.cls, type) and issubclass(self.cls, Strategy)
        return list(self.CHECKS) if ok else ["loads_under_its_name"]

    def run(self, check: str) -> CheckResult:
        fn = getattr(self, "check_" + check)
        return run_check(check, fn, (fn.__doc__ or check).strip().splitlines()[0])

    def run_all(self) -> list[CheckResult]:
        return [self.run(c) for c in self.checks()]

    # ----- helpers -------------------------------------------------------------------------
    @property
    def pool(self) -> PoolStats:
        """200 regions, ~30% labelled, with views."""
        if self._pool is None:
            self._pool = synthetic_pool(200, np.random.default_rng(21), labelled_fraction=0.3, views=True)
        return self._pool

    def picks(self, k, pool: PoolStats | None = None, seed: int = 3) -> np.ndarray:
        pool = pool or self.pool
        n_unl = int((~pool.labelled).sum())
        k = {"all": n_unl, "more": n_unl + 5}.get(k, k)
        return np.asarray(self.cls().select(pool, k, np.random.default_rng(seed)))

    def each_k(self):
        n_unl = int((~self.pool.labelled).sum())
        for k in self.KS:
            yield {"all": n_unl, "more": n_unl + 5}.get(k, k), self.picks(k)

    # ----- checks --------------------------------------------------------------------------
    def check_loads_under_its_name(self) -> None:
        """the strategy imports, is a Strategy, and its `name` is its entry-point name"""
        expect(self.cls is not None, self.load_error)
        expect(isinstance(self.cls, type) and issubclass(self.cls, Strategy), f"{self.cls!r} is not a Strategy subclass")
        s = self.cls()
        expect(bool(s.name), "name is empty: set it to the entry-point name")
        if self.entry_name is not None:
            expect(s.name == self.entry_name, f"name is {s.name!r}, its entry point {self.entry_name!r}")

    def check_needs_are_pool_fields(self) -> None:
        """`needs` is a frozenset of PoolStats fields the loop computes, readable on the class"""
        needs = self.cls.needs
        expect(isinstance(needs, frozenset), f"needs is a {type(needs).__name__}, not a frozenset")
        expect(needs <= NEEDS, f"needs {sorted(needs - NEEDS)} are not PoolStats fields the loop computes ({', '.join(sorted(NEEDS))})")
        expect(self.cls().needs == needs, "an instance's needs differ from the class's")

    def check_returns_integer_ids(self) -> None:
        """select returns a 1-D array of integer region ids"""
        for k, p in self.each_k():
            expect(p.ndim == 1 and p.dtype.kind == "i", f"select(k={k}) returned {p.dtype} of shape {p.shape}, not 1-D integers")

    def check_returns_min_k_ids(self) -> None:
        """select returns exactly min(k, #unlabelled) ids"""
        n_unl = int((~self.pool.labelled).sum())
        for k, p in self.each_k():
            expect(len(p) == min(k, n_unl), f"select(k={k}) returned {len(p)} ids with {n_unl} unlabelled, expected {min(k, n_unl)}")

    def check_returns_distinct_ids(self) -> None:
        """select returns no id twice"""
        for k, p in self.each_k():
            expect(len(np.unique(p)) == len(p), f"select(k={k}) returned {len(p) - len(np.unique(p))} duplicate ids")

    def check_returns_only_unlabelled_ids(self) -> None:
        """select returns only ids of regions not labelled yet"""
        for k, p in self.each_k():
            expect(((p >= 0) & (p < self.pool.num_regions)).all(), f"select(k={k}) returned ids outside 0..{self.pool.num_regions - 1}")
            p = p.astype(np.int64) if np.all(p == np.round(p)) else p  # whole-number floats: returns_integer_ids says so
            bad = p[self.pool.labelled[p]]
            expect(len(bad) == 0, f"select(k={k}) returned labelled regions {bad[:5].tolist()}")

    def check_same_rng_state_same_ids(self) -> None:
        """the same rng state gives the same ids, in the same order"""
        for k, p in self.each_k():
            expect(p.tolist() == self.picks(k).tolist(), f"select(k={k}) returned other ids for the same rng state")

    def check_k_of_zero_or_less_returns_nothing(self) -> None:
        """k = 0 or negative returns no ids"""
        for k in (0, -3):
            expect(len(self.picks(k)) == 0, f"select(k={k}) returned ids")

    def check_selects_from_an_empty_labelled_set(self) -> None:
        """with nothing labelled yet, select(k=10) returns 10 distinct ids"""
        pool = synthetic_pool(120, np.random.default_rng(22), labelled_fraction=0.0, views=True)
        p = self.picks(10, pool, seed=1)
        expect(len(np.unique(p)) == 10 and len(p) == 10, f"returned {len(p)} ids ({len(np.unique(p))} distinct), expected 10")

    def check_a_missing_need_is_a_value_error(self) -> None:
        """a pool without a field in `needs` is a ValueError naming it"""
        for field in sorted(self.cls.needs & NEEDS):
            broken = synthetic_pool(30, np.random.default_rng(0), views=True)
            setattr(broken, field, None)
            try:
                self.cls().select(broken, 3, np.random.default_rng(0))
            except ValueError as e:
                expect(field in str(e), f"the error for a pool without {field} does not name it: {e}")
            else:
                raise AssertionError(f"select on a pool whose {field} is None did not raise ValueError")


def check_strategy(strategy: str | type[Strategy]) -> list[CheckResult]:
    """Every contract check of the strategy (an entry-point name or a Strategy subclass), as
    (check name, passed, message); docs/extending.md#checking-a-plugin."""
    return StrategySuite(strategy).run_all()
