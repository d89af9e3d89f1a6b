"""Selection regions over the training frames: SEEDS superpixels (the paper's) or whole images.

Every pixel of every training frame belongs to exactly one region; ids are global and contiguous
per frame in training-frame order (frame 0 owns ids 0..r0-1, frame 1 the next ones, ...).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_save_npz
from ..errors import InputError


@dataclass(frozen=True)
class SeedsParams:
    """SEEDS parameters (paper Sec. IV-C: 300 superpixels per image, cv2.ximgproc SEEDS).

    SEEDS cannot always reach the requested count: it depends on image size and `num_levels`
    (OpenCV's block grid). With `num_levels=None` every level in 2..6 is tried and the one whose
    actual count is closest to `superpixels` is kept (ties: fewer levels, the coarser blocks).
    """

    superpixels: int = 300
    num_levels: int | None = None
    prior: int = 2  # boundary smoothing, OpenCV's default
    histogram_bins: int = 5  # OpenCV's default
    iterations: int = 4  # OpenCV's default
    colour_space: str = "lab"  # SEEDS histograms in CIELAB: perceptual colour distances


@dataclass
class Regions:
    maps: np.ndarray  # [n_train, H, W] int32 global region ids
    granularity: str

    def __post_init__(self) -> None:
        self.maps = np.ascontiguousarray(self.maps, dtype=np.int32)
        per_frame = [np.unique(m) for m in self.maps]
        ids = np.concatenate(per_frame)
        # Each frame owns one contiguous id range, in frame order, and no id is shared by frames.
        if not np.array_equal(ids, np.arange(ids.shape[0])):
            raise ValueError("region ids must be global, contiguous per frame and in frame order")
        self.frames = np.repeat(np.arange(len(per_frame)), [len(u) for u in per_frame])
        self.sizes = np.bincount(self.maps.ravel(), minlength=ids.shape[0]).astype(np.int64)

    @property
    def num_regions(self) -> int:
        return int(self.sizes.shape[0])

    def save(self, path: Path) -> None:
        atomic_save_npz(path, maps=self.maps, granularity=np.array(self.granularity))

    @classmethod
    def load(cls, path: Path) -> "Regions":
        try:
            with np.load(path) as z:
                return cls(maps=z["maps"], granularity=str(z["granularity"]))
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise InputError(f"{path}: not a readable region file ({e or type(e).__name__})") from None


def seeds_grid_fits(width: int, height: int, superpixels: int) -> bool:
    """Whether OpenCV's SEEDS can start from a block grid of two levels or more for this request.

    SEEDS (cv2.ximgproc, seeds.cpp `initialize`) asks for at least 10 superpixels, lays them out as
    nh = floor(sqrt(n H / W)) rows of nw = floor(nh W / H), and drops block levels until a block is
    at least one pixel. With fewer than two levels left it crashes (segfault) or, below one, loops
    forever; two levels need 2 nw <= W and 2 nh <= H. The same arithmetic here, in float32 as there.
    """
    n = max(int(superpixels), 10)
    nh = int(np.sqrt(np.float32(n) * np.float32(height) / np.float32(width)))
    nw = nh * width // height
    return nh >= 1 and nw >= 1 and 2 * nw <= width and 2 * nh <= height


def seeds_limit(width: int, height: int) -> int:
    """The most superpixels SEEDS can be asked for on a width x height image (0: none at all)."""
    if not seeds_grid_fits(width, height, 10):
        return 0
    lo, hi = 10, width * height  # fits(lo) holds; the grid grows with the request
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if seeds_grid_fits(width, height, mid) else (lo, mid - 1)
    return lo


def check_seeds_request(width: int, height: int, superpixels: int) -> None:
    """One InputError, before OpenCV is called, for a request SEEDS would crash or hang on."""
    if seeds_grid_fits(width, height, superpixels):
        return
    limit = seeds_limit(width, height)
    if limit == 0:
        raise InputError(
            f"the {width}x{height} working image is too small for SEEDS superpixels: "
            "use a larger --model-config.image-width or --granularity image"
        )
    raise InputError(
        f"--superpixels {superpixels} is more than SEEDS can make on the {width}x{height} working image: "
        f"at most {limit} there (ask for fewer or use a larger --model-config.image-width)"
    )


def seeds_superpixels(image: np.ndarray, params: SeedsParams) -> np.ndarray:
    """Local superpixel labels 0..n-1 (compacted) for one RGB uint8 image."""
    h, w = image.shape[:2]
    check_seeds_request(w, h, params.superpixels)
    src = cv2.cvtColor(image, cv2.COLOR_RGB2LAB) if params.colour_space == "lab" else image
    levels = [params.num_levels] if params.num_levels else [2, 3, 4, 5, 6]
    best = None
    for lv in levels:
        seeds = cv2.ximgproc.createSuperpixelSEEDS(
            w, h, 3, params.superpixels, lv, params.prior, params.histogram_bins, False
        )
        seeds.iterate(src, params.iterations)
        _, labels = np.unique(seeds.getLabels(), return_inverse=True)
        labels = labels.reshape(h, w)
        gap = abs(int(labels.max()) + 1 - params.superpixels)
        if best is None or gap < best[0]:
            best = (gap, labels)
    return best[1].astype(np.int32)


def _stack_global(local_maps: list[np.ndarray]) -> np.ndarray:
    out, offset = [], 0
    for m in local_maps:
        out.append(m + offset)
        offset += int(m.max()) + 1
    return np.stack(out)


def superpixel_regions(images: np.ndarray, params: SeedsParams = SeedsParams()) -> Regions:
    return Regions(_stack_global([seeds_superpixels(im, params) for im in images]), "superpixel")


def image_regions(num_frames: int, height: int, width: int) -> Regions:
    """One region per training image (the paper's image-level granularity, Table 2)."""
    return Regions(np.broadcast_to(np.arange(num_frames, dtype=np.int32)[:, None, None], (num_frames, height, width)), "image")


def cached_regions(images: np.ndarray, granularity: str, params: SeedsParams, cache_dir: Path | None) -> Regions:
    """Regions for these training images, computed once per content, resolution and parameters."""
    n, h, w = images.shape[:3]
    if granularity == "image":
        return image_regions(n, h, w)
    if granularity != "superpixel":
        raise InputError(f"unknown granularity '{granularity}': use superpixel or image")
    if cache_dir is None:
        return superpixel_regions(images, params)
    key = hashlib.sha1(images.tobytes() + json.dumps(params.__dict__, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache_dir) / f"seeds-{w}x{h}-{n}-{key}.npz"
    if path.exists():
        return Regions.load(path)
    regions = superpixel_regions(images, params)
    regions.save(path)
    return regions
