"""The contract suite for plugins: run it on an adapter or a strategy before publishing it
(docs/extending.md#checking-a-plugin).

    from semal_plugin.testing import check_adapter, check_strategy
    for name, passed, message in check_adapter("my_field"):   # or the FieldModel subclass itself
        print("ok " if passed else "FAIL", name, message)

or, from a shell, `semal-plugin check-adapter my_field` / `semal-plugin check-strategy my_strategy`
(exit 0 when every check passes, 1 when one fails). The checks run on the CPU, on a tiny built-in
room rendered locally (`tiny_scene`), and on seeded synthetic pools (`synthetic_pool`). In pytest,
parametrise over `AdapterSuite(name).checks()` and assert `AdapterSuite(name).run(check).passed`.
"""

from .adapters import AdapterSuite, check_adapter
from .core import CheckResult
from .scene import tiny_scene
from .strategies import StrategySuite, check_strategy, synthetic_pool

__all__ = ["AdapterSuite", "CheckResult", "StrategySuite", "check_adapter", "check_strategy", "synthetic_pool", "tiny_scene"]
