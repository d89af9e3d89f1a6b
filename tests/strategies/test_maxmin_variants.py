"""The max-min variants are rows of one table (strategies.maxmin.VARIANTS): their entry points in
pyproject.toml and in the installed metadata, their classes, `needs` and report labels follow it."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from semal_plugin.plugins import STRATEGY_GROUP, available, load_plugin
from semal_plugin.strategies import maxmin
from semal_plugin.strategies.base import Strategy, get_strategy
from semal_plugin.strategies.maxmin import STRATEGIES, VARIANTS, MaxMin, MaxMinVariant

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"
MODULE = "semal_plugin.strategies.maxmin"


def pyproject_entry_points() -> dict[str, str]:
    return tomllib.loads(PYPROJECT.read_text())["project"]["entry-points"][STRATEGY_GROUP]


def test_pyproject_entry_points_are_the_variant_table():
    eps = pyproject_entry_points()
    maxmin_eps = {name: value for name, value in eps.items() if value.startswith(MODULE + ":")}
    assert maxmin_eps == {v.name: f"{MODULE}:{v.class_name}" for v in VARIANTS.values()}
    assert set(VARIANTS) == {"maxmin", "entropy_feature", "entropy_spatial", "maxmin_balanced", "maxmin_classbal", "maxmin_rarity"}


def test_installed_entry_points_load_the_class_of_each_row():
    installed = available(STRATEGY_GROUP)
    for name, v in VARIANTS.items():
        assert installed[name].value == f"{MODULE}:{v.class_name}", "reinstall: the metadata is older than pyproject.toml"
        cls = load_plugin(STRATEGY_GROUP, name, Strategy)
        assert cls is STRATEGIES[name] is getattr(maxmin, v.class_name)
        assert issubclass(cls, MaxMin) and cls.variant is v
        assert (cls.name, cls.needs, cls.label) == (v.name, v.needs, v.label)  # without instantiating
        s = get_strategy(name)
        assert (s.name, s.needs, s.label) == (v.name, v.needs, v.label)


def test_needs_follow_from_the_terms():
    need = {(u, d): MaxMinVariant("x", "x", u, d).needs for u in ("entropy", "entropy_x_rarity", "rarity", None)
            for d in ((), ("feature",), ("spatial",), ("feature", "spatial")) if u or d}
    assert need["entropy", ()] == {"entropy"}
    assert need["rarity", ("feature",)] == {"class_probs", "features"}
    assert need["entropy_x_rarity", ("feature", "spatial")] == {"entropy", "class_probs", "features", "centroids"}
    assert need[None, ("spatial",)] == {"centroids"}
    assert VARIANTS["maxmin_rarity"].needs == {"features", "class_probs"}


@pytest.mark.parametrize(
    "kwargs, reason",
    [
        (dict(unary=None, distances=()), "needs at least one term"),
        (dict(unary="entropy", distances=("spatial", "feature")), "distances must be a subset"),  # not in d_f, d_s order
        (dict(unary="entropy", distances=("feature", "feature")), "distances must be a subset"),
        (dict(unary="entropy", distances=("colour",)), "distances must be a subset"),
        (dict(unary="margin", distances=("feature",)), "unary must be one of"),
        (dict(unary="entropy", distances=("feature",), scaling="minmax"), "scaling must be one of"),
    ],
)
def test_a_variant_that_is_no_combination_of_the_terms_is_refused(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        MaxMinVariant("bad", "bad", **kwargs)


def test_maxmin_without_a_variant_is_refused():
    with pytest.raises(TypeError, match="MaxMinVariant"):
        MaxMin()


def test_the_report_labels_are_the_strategies_labels():
    from semal_plugin.experiments import report

    for name, v in VARIANTS.items():
        assert report.display(name) == v.label
    assert report.display("coreset") == "CoreSet" and report.display("random") == "Random"
    assert report.display("not_installed") == "not_installed"
    # the report's order: the baselines, then the table's rows, then anything else by name
    order = sorted(["maxmin_rarity", "zzz", "maxmin", "random", "entropy_feature", "aaa"], key=report._strategy_key)
    assert order == ["random", "entropy_feature", "maxmin", "maxmin_rarity", "aaa", "zzz"]
