"""ViewAL's cross-view statistics (Siddiqui et al. 2020, paper Sec. IV-C).

Every pixel u of frame i with a valid depth is back-projected, X = T_c2w,i K_i^-1 [u z, v z, z], and
projected into every other frame j (pixel index = floor of the continuous image coordinate, which
is the reference's rounding in the +0.5-centre convention of semal_plugin.geometry.rays); points behind the
camera or outside the image are dropped, and so are those failing the occlusion test
    ||X - backproject_j(u', depth_j(u'))|| < tol,  tol = max(threshold, pixel_tolerance * z_j / f_j).
`threshold` (default 2 cm) is the absolute floor for fine images; the second term scales with the
size of one target pixel on the surface (z_j / f_j metres), because rounding to a pixel centre alone
moves the back-projected point by up to ~0.7 pixel footprints, and more on slanted surfaces; at
80x60 in a room that footprint is several centimetres. Both are keyword arguments.

For each pixel u of frame j, with the set V_j(u) of probabilities landing on it (its own included):
    VE_j(u) = H(mean_{P in V_j(u)} P),   VD_j(u) = mean_{P in V_j(u)} KL(P_j(u) || P).
Region scores are means over the region's pixels. overlap[a, b] = fraction of region a's pixels
that land in region b of another frame and pass the occlusion test (scipy CSR [R, R]).

Vectorised in torch on the device of the inputs (or `device`): a few source frames per step, each
against all other frames at once; no loop over pixels.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

from ..geometry.projection import as_tensor, backproject_depth, match_into
from .stats import ViewStats

_CHUNK = 1 << 18  # correspondences per accumulation step (bounds the [m, C] temporaries)
# Source-target-pixel triples per dense matching step: few, large torch ops (each op is a kernel
# launch on a GPU and a thread-pool wake-up on a CPU) at a bounded memory (~100 MB).
_BATCH = 1 << 21


def compute_view_stats(
    probs,
    depths,
    poses,
    intrinsics,
    region_maps,
    threshold: float = 0.02,
    pixel_tolerance: float = 1.5,
    num_regions: int | None = None,
    eps: float = 1e-8,
    device: torch.device | str | None = None,
) -> ViewStats:
    """ViewStats from per-frame softmax probs [n, h, w, C], z-depths [n, h, w] (metres, 0 = none),
    camera-to-world OpenCV poses [n, 4, 4], continuous K [n, 3, 3] at the (h, w) resolution and
    global region maps [n, h, w] (ids >= 0; negative = no region). R = num_regions, or the largest
    id + 1. Inputs may be numpy arrays or torch tensors."""
    if device is None:
        device = probs.device if isinstance(probs, torch.Tensor) else torch.device("cpu")
    P = as_tensor(probs, device)
    n, h, w, C = P.shape
    hw = h * w
    D = as_tensor(depths, device)
    T = as_tensor(poses, device)
    Ks = as_tensor(intrinsics, device)
    regions = as_tensor(region_maps, device, torch.int64)
    if D.shape != (n, h, w) or regions.shape != (n, h, w) or T.shape != (n, 4, 4) or Ks.shape != (n, 3, 3):
        raise ValueError(
            f"compute_view_stats: shapes disagree: probs {tuple(P.shape)}, depths {tuple(D.shape)}, "
            f"region_maps {tuple(regions.shape)}, poses {tuple(T.shape)}, intrinsics {tuple(Ks.shape)}"
        )
    regions = regions.reshape(n, hw)
    R = int(num_regions) if num_regions is not None else int(regions.max().item()) + 1

    P = P.reshape(n, hw, C)
    # [P, log P] side by side: one gather and one scatter per correspondence chunk.
    PL = torch.cat([P, torch.log(P.clamp_min(eps))], -1)
    X = backproject_depth(D, T, Ks)  # [n, hw, 3]
    valid = (D.reshape(n, hw) > 0) & torch.isfinite(D.reshape(n, hw))

    # Per target pixel (flat j * hw + u'), the pixel's own view included: count, sum of the landing
    # P and sum of the landing log P. KL(P_j || P_i) = sum P_j log P_j - P_j . log P_i, so the
    # mean KL needs only these sums: VD = (H_neg * count - P_j . sum log P_i) / count.
    flat_pl = PL.reshape(n * hw, 2 * C)
    flat_reg = regions.reshape(-1)
    sums = flat_pl.clone()
    count = torch.ones(n * hw, device=device)
    pair_keys, pair_counts = [], []
    frames = torch.arange(n, device=device)
    group = max(1, _BATCH // (n * hw))  # source frames per dense [G, n, hw] step
    for i0 in range(0, n, group):
        i1 = min(n, i0 + group)
        g, tgt, src, pix = match_into(
            X[i0:i1], valid[i0:i1], D, T, Ks, threshold, pixel_tolerance,
            exclude=frames[i0:i1, None] == frames[None],
        )
        src = (i0 + g) * hw + src
        dest = tgt * hw + pix
        for s in range(0, len(dest), _CHUNK):
            d = dest[s : s + _CHUNK]
            sums.index_add_(0, d, flat_pl.index_select(0, src[s : s + _CHUNK]))
            count.index_add_(0, d, torch.ones_like(d, dtype=count.dtype))
        a = flat_reg.index_select(0, src)
        b = flat_reg.index_select(0, dest)
        ok = (a >= 0) & (b >= 0)
        keys, cnt = torch.unique(a[ok] * R + b[ok], return_counts=True)
        pair_keys.append(keys)
        pair_counts.append(cnt)

    # Final per-pixel scores in float64 (the KL form above cancels for near-identical views), one
    # frame at a time to bound the memory.
    ve_pix = torch.empty(n * hw, dtype=torch.float64, device=device)
    vd_pix = torch.empty(n * hw, dtype=torch.float64, device=device)
    for j in range(n):
        sl = slice(j * hw, (j + 1) * hw)
        acc, cnt, own = sums[sl].double(), count[sl].double(), PL[j].double()
        mean = acc[:, :C] / cnt[:, None]
        ve_pix[sl] = -(mean * torch.log(mean.clamp_min(eps))).sum(-1)
        neg_h = (own[:, :C] * own[:, C:]).sum(-1)
        vd_pix[sl] = ((neg_h * cnt - (own[:, :C] * acc[:, C:]).sum(-1)) / cnt).clamp_min(0.0)

    reg = regions.reshape(-1)
    inside = reg >= 0
    size = torch.bincount(reg[inside], minlength=R).to(torch.float64)
    ve = torch.bincount(reg[inside], weights=ve_pix[inside], minlength=R) / size.clamp_min(1)
    vd = torch.bincount(reg[inside], weights=vd_pix[inside], minlength=R) / size.clamp_min(1)

    if pair_keys:
        keys = torch.cat(pair_keys).cpu().numpy()
        cnt = torch.cat(pair_counts).cpu().numpy().astype(np.float64)
    else:
        keys, cnt = np.zeros(0, dtype=np.int64), np.zeros(0)
    a, b = np.divmod(keys, R)
    size_np = size.cpu().numpy()
    overlap = sp.coo_matrix((cnt / np.maximum(size_np[a], 1.0), (a, b)), shape=(R, R)).tocsr()
    overlap.sum_duplicates()
    return ViewStats(view_entropy=ve.cpu().numpy(), view_divergence=vd.cpu().numpy(), overlap=overlap)
