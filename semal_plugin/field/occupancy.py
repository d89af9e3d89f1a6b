"""The occupancy grid of depth-guided sampling (a CPU departure of the presets,
docs/departures.md#depth-guided-sampling): built once from sensor depth (`OccupancyGrid`), or learned
from the field's own density while it trains (`DensityGrid`, Instant-NGP's density grid;
docs/departures.md#learned-occupancy)."""

from __future__ import annotations

import base64
import json

import numpy as np
import torch


class OccupancyGrid:
    """A boolean voxel grid of where surfaces are, for depth-guided sampling.

    Built once from back-projected sensor depth (`from_points`) and dilated, so every observed
    surface sits inside an occupied shell a few voxels thick. `bands` finds, for each ray, the
    t-intervals of the first occupied runs it meets; adapters place their samples there instead of
    spreading them over near..far. Empty space is skipped with a Chebyshev distance field (voxels
    to the nearest occupied one, from repeated 3x3x3 max-pooling, capped at `MAX_SKIP`): a step of
    `distance - 1` voxels cannot enter an occupied voxel, so rays reach surfaces in a few steps.
    """

    MAX_SKIP = 16
    # Grids with fewer voxels than this index them in float32 arithmetic, exactly (bands).
    FLOAT_INDEX_MAX = 1 << 24

    def __init__(self, occupied: torch.Tensor, lo: torch.Tensor, voxel: float):
        self.occupied = occupied  # [X, Y, Z] bool
        self.lo = lo  # [3] world position of the grid corner
        self.voxel = float(voxel)  # edge length of the cubic voxels, metres
        self.distance = self._chebyshev_distance(occupied)  # [X*Y*Z] uint8, 0 = occupied

    @classmethod
    def _chebyshev_distance(cls, occupied: torch.Tensor) -> torch.Tensor:
        reach = occupied.to(torch.float32)[None, None]
        dist = torch.full(occupied.shape, cls.MAX_SKIP, dtype=torch.uint8, device=occupied.device)
        dist[occupied] = 0
        for k in range(1, cls.MAX_SKIP):
            reach = torch.nn.functional.max_pool3d(reach, 3, stride=1, padding=1)
            new = (reach[0, 0] > 0) & (dist == cls.MAX_SKIP)
            if not new.any():
                break
            dist[new] = k
        return dist.flatten()

    @classmethod
    def from_points(
        cls, points: np.ndarray, resolution: int, dilation: int, margin: int = 2, device: torch.device | str = "cpu"
    ) -> "OccupancyGrid":
        """Voxelise points [P, 3]: `resolution` cells along the longest extent, cubic voxels,
        `margin` empty cells of padding around the bounds, then dilate by `dilation` voxels."""
        pts = torch.as_tensor(np.asarray(points, dtype=np.float32))
        lo, hi = pts.min(0).values, pts.max(0).values
        voxel = max(float((hi - lo).max()) / resolution, 1e-6)
        lo = lo - margin * voxel
        dims = torch.ceil((hi - lo) / voxel).long() + margin + 1
        idx = ((pts - lo) / voxel).long()
        idx = torch.minimum(idx.clamp(min=0), dims - 1)
        occ = torch.zeros(tuple(dims.tolist()), dtype=torch.float32)
        occ[idx[:, 0], idx[:, 1], idx[:, 2]] = 1.0
        if dilation > 0:
            k = 2 * dilation + 1
            occ = torch.nn.functional.max_pool3d(occ[None, None], k, stride=1, padding=dilation)[0, 0]
        return cls(occ.bool().to(device), lo.to(device), voxel)

    def to(self, device: torch.device | str) -> "OccupancyGrid":
        return OccupancyGrid(self.occupied.to(device), self.lo.to(device), self.voxel)

    def state(self) -> dict:
        """Plain tensors for a checkpoint (bits packed: 8 voxels a byte)."""
        flat = self.occupied.flatten().cpu().numpy()
        return {
            "bits": torch.from_numpy(np.packbits(flat)),
            "shape": list(self.occupied.shape),
            "lo": self.lo.cpu(),
            "voxel": self.voxel,
        }

    def to_json(self) -> str:
        """state() as JSON (bits base64-encoded), for metadata such as an ONNX export's."""
        g = self.state()
        bits = base64.b64encode(g["bits"].numpy().tobytes()).decode("ascii")
        return json.dumps({"bits": bits, "shape": g["shape"], "lo": g["lo"].tolist(), "voxel": g["voxel"]})

    @classmethod
    def from_json(cls, text: str, device: torch.device | str) -> "OccupancyGrid":
        g = json.loads(text)
        bits = torch.from_numpy(np.frombuffer(base64.b64decode(g["bits"]), np.uint8).copy())
        return cls.from_state({"bits": bits, "shape": g["shape"], "lo": torch.tensor(g["lo"]), "voxel": g["voxel"]}, device)

    @classmethod
    def from_state(cls, state: dict, device: torch.device | str) -> "OccupancyGrid":
        """The grid of `state()`: a DensityGrid where the state holds a learned density."""
        if "density" in state and cls is OccupancyGrid:
            return DensityGrid.from_state(state, device)
        n = int(np.prod(state["shape"]))
        flat = np.unpackbits(state["bits"].numpy(), count=n).astype(bool)
        occ = torch.from_numpy(flat.reshape(state["shape"])).to(device)
        return cls(occ, state["lo"].to(device), state["voxel"])

    @property
    def bounds(self) -> torch.Tensor:
        """[2, 3] world-space corners of the grid."""
        dims = torch.tensor(self.occupied.shape, device=self.lo.device, dtype=self.lo.dtype)
        return torch.stack([self.lo, self.lo + dims * self.voxel])

    def bands(
        self,
        origins: torch.Tensor,
        dirs: torch.Tensor,
        near: float,
        far: float,
        runs: int = 1,
        step: float = 0.5,
        max_band: int = 16,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(t0, t1, hits): the first `runs` occupied runs along each ray, t0/t1 [R, runs], hits [R].

        Near surfaces the grid is probed every `step` voxels (metric length), so an occupied shell
        at least two probes thick along the ray is never skipped (a dilation of one voxel makes
        every shell three voxels thick). A run ends at the first empty probe, at most `max_band`
        probes past its entry (grazing rays), and starts one probe before the entry. Runs a ray
        does not reach are empty intervals at the end of its last run. Where a ray meets nothing,
        hits is 0 and its first interval is the whole (near, far). Later runs catch rays that only
        graze an object's (dilated) silhouette before meeting the surface behind it.
        """
        dims = self.occupied.shape
        a = (origins - self.lo) / self.voxel  # ray origin and direction in voxel units
        b = dirs / self.voxel
        # Slab intersection with the grid box [0, dims] gives each ray's span inside the grid.
        top = torch.tensor(dims, device=a.device, dtype=a.dtype)
        inv = 1.0 / torch.where(b.abs() < 1e-12, torch.full_like(b, 1e-12), b)
        ta, tb = -a * inv, (top - a) * inv
        t_in = torch.minimum(ta, tb).amax(-1).clamp(min=near)
        t_out = torch.maximum(ta, tb).amin(-1).clamp(max=far)
        dt = step / b.norm(dim=-1)  # t-increment of one probe
        exact_float = a.dtype == torch.float32 and self.distance.numel() < self.FLOAT_INDEX_MAX
        index_dtype = a.dtype if exact_float else torch.long
        strides = torch.tensor([dims[1] * dims[2], dims[2], 1], device=a.device, dtype=index_dtype)
        hi_idx = torch.tensor(dims, device=a.device, dtype=index_dtype) - 1
        zero = torch.zeros_like(hi_idx)

        def cells(aa, bb, t):  # flat voxel index of the points a + t b (voxel units)
            p = torch.addcmul(aa, t[:, None], bb)
            if exact_float:
                # Clamped and truncated in float32, then one product with the strides: integers
                # below 2^24 throughout, so exactly the index of the int64 path, in fewer kernels.
                return (p.clamp_(min=zero, max=hi_idx).trunc_() @ strides).long()
            return (torch.minimum(p.long().clamp_(min=0), hi_idx) * strides).sum(-1)

        t0 = torch.empty(len(a), runs, device=a.device, dtype=a.dtype)
        t1 = torch.empty_like(t0)
        hits = torch.zeros(len(a), device=a.device, dtype=torch.long)
        start = t_in.clone()
        ids = torch.nonzero(t_in < t_out).squeeze(1)
        # Per ray, what the march reads: origin, direction (voxel units), t per voxel, t_out; one
        # table so that compacting the marching rays is one gather (the march's cost is per-step
        # kernel count, not arithmetic).
        static = torch.cat([a, b, (dt / step)[:, None], t_out[:, None]], 1)
        for r in range(runs):
            # Skip empty space: advance by the distance to the nearest occupied voxel minus one
            # voxel. The rays still marching are kept compacted, so each pass costs what is left.
            t = start.clone()
            hit = torch.zeros_like(t_in, dtype=torch.bool)
            S, T = static[ids], start[ids]
            while len(ids):
                d = self.distance[cells(S[:, :3], S[:, 3:6], T)]
                now = d == 0
                hit_ids = ids[now]
                hit[hit_ids] = True
                t[hit_ids] = T[now]
                T = T + (d.to(a.dtype) - 1.0).clamp_(min=step) * S[:, 6]
                keep = torch.nonzero(~now & (T < S[:, 7])).squeeze(1)
                ids, S, T = ids[keep], S[keep], T[keep]
            # End of the run: the first empty probe after the entry, at most max_band probes on.
            rays = torch.nonzero(hit).squeeze(1)
            k = torch.arange(1, max_band + 1, device=a.device, dtype=a.dtype)
            tk = t[rays, None] + k * dt[rays, None]  # [H, K]
            ar, br = a[rays][:, None, :].expand(-1, max_band, -1), b[rays][:, None, :].expand(-1, max_band, -1)
            occ = self.distance[cells(ar.reshape(-1, 3), br.reshape(-1, 3), tk.flatten())].reshape(-1, max_band) == 0
            occ &= tk < t_out[rays, None]
            n_run = torch.cumprod(occ.to(torch.uint8), -1).sum(-1)  # occupied probes after the entry
            end = torch.minimum(t[rays] + (n_run.to(a.dtype) + 1) * dt[rays], t_out[rays])
            t0[:, r] = start  # no run: an empty interval where the last one ended
            t1[:, r] = start
            t0[rays, r] = torch.maximum(t[rays] - dt[rays], start[rays])
            t1[rays, r] = end
            hits += hit
            start = t1[:, r].clone()
            ids = rays[end < t_out[rays]]
        miss = hits == 0
        t0[miss, 0] = near
        t1[miss, 0] = far
        t0[miss, 1:] = far
        t1[miss, 1:] = far
        return t0, t1, hits


class DensityGrid(OccupancyGrid):
    """Instant-NGP's density grid (Mueller et al. 2022, Sec. 4 and Appendix E.2), for scenes without
    sensor depth: a grid of density values over the field's box, learned from the field's own
    density, whose occupied cells (density above a threshold, dilated) are the OccupancyGrid that
    `bands` marches, so that sample placement is that of depth-guided sampling.

    - Cells that no training camera sees (centre outside every image, or nearer than near / farther
      than far) hold -1 and are never occupied (Instant-NGP marks them so too).
    - Until its first update the grid is empty: every ray misses it and takes (near, far), i.e.
      stratified samples (the warm-up, VolumetricConfig.grid_warmup).
    - `update`: every visible cell's value decays by `decay` (0.95), then each chosen cell takes the
      maximum of its value and the field's density at a uniform random point inside it. The first
      update chooses every visible cell; later ones a share of them, half uniformly among the
      visible cells and half among the occupied ones (Instant-NGP's split).
    - Occupied: density > min(sigma_t, mean density of the visible cells), sigma_t =
      -ln(1 - opacity) / voxel, the density at which one voxel's length of ray is `opacity` opaque.
      Instant-NGP thresholds the opacity 0.01 of its smallest ray-marching step (sqrt(3)/1024 of a
      unit box, sigma_t = 0.01 x 1024 / sqrt(3)); our rays take a few samples per band, not a fixed
      step, so the length is the voxel's edge (in metres: our density is per metre). The mean
      (instant-ngp's code, min(threshold, mean)) keeps an undertrained field's grid from emptying.

    `state()` holds the density too, so that a checkpoint resumes the learned grid exactly.
    """

    def __init__(
        self,
        density: torch.Tensor,
        lo: torch.Tensor,
        voxel: float,
        updates: int = 0,
        opacity: float = 0.01,
        dilation: int = 0,
        occupied: torch.Tensor | None = None,
    ):
        self.density = density  # [X, Y, Z] float32; -1 = no training camera sees the cell
        self.updates = int(updates)
        self.opacity, self.dilation = float(opacity), int(dilation)
        occ = occupied if occupied is not None else self.occupancy(density, voxel, self.opacity, self.dilation, self.updates)
        super().__init__(occ, lo, voxel)

    @classmethod
    def over_box(
        cls, box: np.ndarray, resolution: int, cameras: tuple[np.ndarray, np.ndarray, tuple[int, int]], near: float, far: float,
        opacity: float = 0.01, dilation: int = 0,
    ) -> "DensityGrid":
        """An empty grid over `box` [2, 3]: `resolution` cubic cells along its longest extent.
        cameras: (K [N, 3, 3], camera-to-world [N, 4, 4], (width, height)) of the training frames."""
        box = torch.as_tensor(np.asarray(box, dtype=np.float32))
        lo, hi = box[0], box[1]
        voxel = max(float((hi - lo).max()) / resolution, 1e-6)
        dims = torch.ceil((hi - lo) / voxel).long().clamp(min=1)
        density = torch.zeros(tuple(dims.tolist()), dtype=torch.float32)
        centres = lo + (cls._coords(dims, torch.arange(density.numel())) + 0.5) * voxel
        seen = torch.zeros(density.numel(), dtype=torch.bool)
        K, c2w, (w, h) = cameras
        for k, pose in zip(torch.as_tensor(np.asarray(K, np.float32)), torch.as_tensor(np.asarray(c2w, np.float32))):
            cam = (centres - pose[:3, 3]) @ pose[:3, :3]  # world -> camera (OpenCV: z forward)
            z = cam[:, 2]
            u = k[0, 0] * cam[:, 0] / z + k[0, 2]
            v = k[1, 1] * cam[:, 1] / z + k[1, 2]
            seen |= (z >= near) & (z <= far) & (u >= 0) & (u <= w) & (v >= 0) & (v <= h)
        density.view(-1)[~seen] = -1.0
        return cls(density, lo, voxel, 0, opacity, dilation)

    @staticmethod
    def _coords(dims: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        """Integer cell coordinates [M, 3] (float32) of flat cell indices."""
        yz = int(dims[1]) * int(dims[2])
        return torch.stack([flat // yz, (flat // int(dims[2])) % int(dims[1]), flat % int(dims[2])], -1).to(torch.float32)

    @staticmethod
    def threshold(density: torch.Tensor, voxel: float, opacity: float) -> float:
        """The density above which a cell is occupied (the class docstring)."""
        sigma_t = -float(np.log1p(-opacity)) / voxel
        seen = density[density >= 0]
        return min(sigma_t, float(seen.mean())) if len(seen) else sigma_t

    @classmethod
    def occupancy(cls, density: torch.Tensor, voxel: float, opacity: float, dilation: int, updates: int) -> torch.Tensor:
        """The occupied cells [X, Y, Z] bool: none before the first update (the warm-up)."""
        if updates == 0:
            return torch.zeros(density.shape, dtype=torch.bool, device=density.device)
        occ = density > cls.threshold(density, voxel, opacity)
        if dilation > 0:
            k = 2 * dilation + 1
            grown = torch.nn.functional.max_pool3d(occ.to(torch.float32)[None, None], k, stride=1, padding=dilation)[0, 0] > 0
            occ = grown & (density >= 0)
        return occ

    def choose_cells(self, share: float, generator: torch.Generator) -> torch.Tensor:
        """Flat indices of the cells an update evaluates: every visible cell at the first update,
        later round(share x visible) cells, half uniformly among the visible ones and half among
        the occupied ones (with repeats)."""
        flat = self.density.view(-1)
        visible = torch.nonzero(flat >= 0).squeeze(1)
        if self.updates == 0 or share >= 1:
            return visible
        n = max(1, int(round(share * len(visible))))
        dev = flat.device
        pick = [visible[torch.randint(len(visible), (n - n // 2,), generator=generator, device=dev)]]
        occupied = torch.nonzero(self.occupied.view(-1)).squeeze(1)
        if len(occupied):
            pick.append(occupied[torch.randint(len(occupied), (n // 2,), generator=generator, device=dev)])
        return torch.cat(pick)

    def update(self, density_fn, cells: torch.Tensor, decay: float, generator: torch.Generator) -> None:
        """One update (the class docstring): decay, then each of `cells` takes max(its value, the
        density `density_fn(points [M, 3]) -> [M]` at a uniform random point inside it)."""
        flat = self.density.view(-1)
        dims = torch.tensor(self.density.shape, device=flat.device)
        u = torch.rand((len(cells), 3), generator=generator, device=flat.device)
        pts = self.lo + (self._coords(dims, cells).to(flat.device) + u) * self.voxel
        sigma = density_fn(pts).to(torch.float32)
        seen = flat >= 0
        flat.copy_(torch.where(seen, flat * decay, flat))
        flat.scatter_reduce_(0, cells, sigma, "amax")
        self.updates += 1
        self.occupied = self.occupancy(self.density, self.voxel, self.opacity, self.dilation, self.updates)
        self.distance = self._chebyshev_distance(self.occupied)

    def to(self, device: torch.device | str) -> "DensityGrid":
        return DensityGrid(self.density.to(device), self.lo.to(device), self.voxel, self.updates, self.opacity,
                           self.dilation, self.occupied.to(device))

    def state(self) -> dict:
        return super().state() | {"density": self.density.cpu(), "updates": self.updates, "opacity": self.opacity,
                                  "dilation": self.dilation}

    @classmethod
    def from_state(cls, state: dict, device: torch.device | str) -> "DensityGrid":
        occ = OccupancyGrid.from_state({k: state[k] for k in ("bits", "shape", "lo", "voxel")}, device).occupied
        return cls(state["density"].to(device), state["lo"].to(device), state["voxel"], state["updates"], state["opacity"],
                   state["dilation"], occ)
