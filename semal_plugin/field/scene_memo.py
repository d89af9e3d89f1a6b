"""Values derived from a scene alone (its sensor-depth points, the occupancy grid, the per-pixel
ray table of depth-guided training), kept for the last scene they were asked for.

Every round of a run creates its field anew on the same scene; building these again each round
took about a fifth of a `fast` round on the CPU (README, "Measured on a 2-core CPU"). Scenes are
not modified once loaded, so a value stays valid while its scene lives; the memo holds the scene
weakly and forgets everything when another scene is asked for.
"""

from __future__ import annotations

import weakref
from typing import Any, Callable, Hashable

from ..scene import Scene


class SceneMemo:
    def __init__(self) -> None:
        self._scene: weakref.ref | None = None
        self._values: dict[Hashable, Any] = {}

    def get(self, scene: Scene, key: Hashable, make: Callable[[], Any]) -> Any:
        """The value of `key` for `scene`, made by `make()` the first time."""
        if self._scene is None or self._scene() is not scene:
            self._scene, self._values = weakref.ref(scene), {}
        if key not in self._values:
            self._values[key] = make()
        return self._values[key]


SCENE_MEMO = SceneMemo()
