"""Shared greedy kernels: k-center (CoreSet) and max-min diversification (paper Alg. 1).

Both are the same farthest-point loop over a running minimum array
    D(x) = min_{y in centres} d'(x, y),   d'(x, y) = h(x) + h(y) + sum_b ||X_b[x] - X_b[y]||
(h = u/2 for max-min; h = 0 and one block for k-center): pick argmax_x D(x) over the candidates,
make it a centre, update D with it. O(K * n_u * f_dim) in the worst case (paper Sec. IV-F).

Exact acceleration (the same picks as the plain loop, tested against a brute-force reference):
D only ever decreases, so a stale D is an upper bound. Only an *active* set A = {D >= tau} is kept
up to date pick by pick (one float32 gemv per block and pick, on contiguous transposed copies);
every other candidate has D < tau, so it cannot be the argmax while max_A D >= tau. When that fails,
stale candidates above a new threshold catch up with the centres they missed through blocked gemms
(BLAS-3, far cheaper per distance than a gemv) and A is rebuilt. The labelled centres enter the same
way: a spread subset bounds every candidate first, the rest is applied lazily in growing chunks.
A catch-up stops for a candidate as soon as it falls below tau (it keeps its stamp and a valid
bound); with a unary term it takes the centres in increasing h and also stops once no remaining
centre can lower the bound (d'(x, y) >= h(x) + h(y)), which leaves the bound bit for bit what
applying every centre gives. These two cut the distances computed for the bench pool (54,000
regions, K = 2,700, semal_plugin.tools.bench_select) from 47.6M to 17.7M (max-min) and from 84M
to 66.5M (CoreSet), with the same picks. Tiles are laid out centres x candidates, so the minimum
over the centres reduces over the leading axis (several times faster in numpy than over rows).

Squared distances come out of one product: with z(x) = [x, |x|^2, 1] and w(y) = [-2y, 1, |y|^2],
|x - y|^2 = z(x) . w(y), on mean-centred float32 data (centring keeps the norms, and so the
cancellation of that form, small).
"""

from __future__ import annotations

import numpy as np

# Pairwise tiles of 128 x 128: the temporaries stay in L1/L2, and the products stay small enough
# that OpenBLAS runs them on one thread (its threaded small gemms collapse by 10x or more when
# the two cores are busy; measured).
_TILE = 1 << 14
_COLS = 128
# Candidates kept up to date per refresh: at least this many, or 1/_ACTIVE_DIV of the pool.
_ACTIVE_MIN = 1024
_ACTIVE_DIV = 16
# Centres applied per catch-up step at first (doubling after each step).
_FIRST_CENTRES = 128


class GreedySpace:
    """Points in one or more Euclidean blocks with an optional unary term (see module docstring).

    blocks: list of [n, d_b] arrays; half_unary: [n] h(x) or None. With one block and no unary
    term the kernel works on squared distances (same argmax / argmin, no square roots).
    """

    def __init__(self, blocks: list[np.ndarray], half_unary: np.ndarray | None = None):
        if not blocks:
            raise ValueError("GreedySpace needs at least one distance block")
        self.z, self.w = [], []
        for b in blocks:
            b = np.asarray(b, dtype=np.float64)
            b = b - b.mean(0)
            sq = np.einsum("ij,ij->i", b, b)
            n, d = b.shape
            z = np.empty((n, d + 2), dtype=np.float32)  # [x, |x|^2, 1]
            z[:, :d], z[:, d], z[:, d + 1] = b, sq, 1.0
            w = np.empty((n, d + 2), dtype=np.float32)  # [-2y, 1, |y|^2]
            np.multiply(b, -2.0, out=w[:, :d])
            w[:, d], w[:, d + 1] = 1.0, sq
            self.z.append(z)
            self.w.append(w)
        self.n = self.z[0].shape[0]
        self.h = None if half_unary is None else np.ascontiguousarray(half_unary, dtype=np.float32)
        self.squared = len(self.z) == 1 and self.h is None

    def _dist(self, zs: list[np.ndarray], ws: list[np.ndarray], hc, out: np.ndarray | None = None) -> np.ndarray:
        """d'(x, y) without the h(x) term (squared distance in squared mode) for gathered rows
        zs[b] = z_b[rows] and columns ws[b] = w_b[cols] ([len(cols), d_b]); hc = h[cols] or None.
        Laid out [len(cols), len(rows)]: the minimum over the centres is then a reduction over the
        leading axis, which runs several times faster than one over contiguous rows."""
        acc = None
        for z, w in zip(zs, ws):
            g = np.matmul(w, z.T, out=out if acc is None else None)
            if not self.squared:
                np.maximum(g, 0.0, out=g)
                np.sqrt(g, out=g)
            acc = g if acc is None else np.add(acc, g, out=acc)
        if hc is not None:
            acc += hc[:, None]
        return acc

    def pairwise(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """d'(rows, cols) as a dense [len(rows), len(cols)] float32 matrix (squared if self.squared)."""
        rows, cols = np.asarray(rows), np.asarray(cols)
        acc = self._dist([z[rows] for z in self.z], [w[cols] for w in self.w], None if self.h is None else self.h[cols]).T
        if self.squared:
            np.maximum(acc, 0.0, out=acc)
        if self.h is not None:
            acc += self.h[rows][:, None]
        return acc

    def to_one(self, rows: np.ndarray, j: int) -> np.ndarray:
        """d'(x, j) for x in rows."""
        return self.pairwise(rows, np.array([j]))[:, 0]

    def min_to(self, rows: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """min over centres of d'(x, c) for each x in rows, tiled so the temporaries stay in cache."""
        nr, nc = len(rows), len(centres)
        out = np.full(nr, np.inf, dtype=np.float32)
        if nc == 0 or nr == 0:
            return out
        cb = min(nc, _COLS)
        rb = max(1, _TILE // cb)
        zs = [z[rows] for z in self.z]
        ws = [w[centres] for w in self.w]
        hc = None if self.h is None else self.h[centres]
        buf = np.empty((cb, min(rb, nr)), dtype=np.float32)
        for r0 in range(0, nr, rb):
            zr = [z[r0 : r0 + rb] for z in zs]
            best = out[r0 : r0 + rb]
            for c0 in range(0, nc, cb):
                wc = [w[c0 : c0 + cb] for w in ws]
                g = self._dist(zr, wc, None if hc is None else hc[c0 : c0 + cb], out=buf[: len(wc[0]), : len(best)])
                np.minimum(best, g.min(0), out=best)
        if self.squared:
            np.maximum(out, 0.0, out=out)
        if self.h is not None:
            out += self.h[rows]  # h(x) is constant over the centres: add it after the min
        return out


def _catch_up(space, candidates, cen, ub, stamp, grp, s, m, tau) -> None:
    """Apply centres cen[s:m] to the candidates `grp` (all at stamp s) in growing chunks, dropping
    those whose bound falls below tau: they stay stale (at stamp s) with a valid upper bound,
    unable to win. With a unary term the centres go in increasing h, and a candidate x is
    complete once h(x) + h(y) >= its bound for the next centre y: every remaining centre has
    d'(x, y) >= h(x) + h(y) (distances are >= 0, and float32 rounding is monotone, so the computed
    d' is too), so none can lower the bound: the same value as applying them all."""
    step = _FIRST_CENTRES
    pending = cen[s:m]
    h = space.h
    if h is not None:
        pending = pending[np.argsort(h[pending], kind="stable")]
    i = 0
    while len(grp) and i < len(pending):
        e = min(len(pending), i + step)
        ub[grp] = np.minimum(ub[grp], space.min_to(candidates[grp], pending[i:e]))
        keep = ub[grp] >= tau
        if h is not None and e < len(pending):
            done = keep & (h[candidates[grp]] + h[pending[e]] >= ub[grp])
            stamp[grp[done]] = m
            keep &= ~done
        grp = grp[keep]
        i, step = e, 2 * step
    stamp[grp] = m

def farthest_first(space: GreedySpace, centres: np.ndarray, candidates: np.ndarray, k: int) -> np.ndarray:
    """The greedy loop: k times pick argmax over remaining candidates of min_{y in centres} d'(x, y),
    then add the pick to the centres. `centres` must be non-empty; `candidates` are row indices.
    Ties go to the lowest candidate position. Returns the picked row indices in pick order."""
    candidates = np.asarray(candidates, dtype=np.int64)
    centres = np.asarray(centres, dtype=np.int64)
    k = min(int(k), len(candidates))
    if k <= 0:
        return np.empty(0, dtype=np.int64)
    if len(centres) == 0:
        raise ValueError("farthest_first needs at least one centre (a labelled region or a start pick)")
    nc = len(candidates)
    # Centre list in application order: a spread (evenly strided) subset of the initial centres
    # first, so that the first catch-up step already gives every candidate a useful bound.
    order = np.argsort(np.arange(len(centres)) % max(1, len(centres) // _FIRST_CENTRES), kind="stable")
    cen = np.empty(len(centres) + k, dtype=np.int64)
    cen[: len(centres)] = centres[order]
    m = len(centres)  # centres in use
    ub = np.full(nc, np.inf, dtype=np.float32)  # upper bound of D; exact where stamp == m
    stamp = np.zeros(nc, dtype=np.int64)  # each candidate has seen cen[:stamp]
    picks = np.empty(k, dtype=np.int64)
    buf = np.empty(nc, dtype=np.float32)
    acc = np.empty(nc, dtype=np.float32)
    n_active = min(nc, max(_ACTIVE_MIN, nc // _ACTIVE_DIV))
    done = 0
    while done < k:
        # Refresh: bring the stale candidates with ub >= tau up to date until some stay above it.
        while True:
            avail = np.flatnonzero(ub > -np.inf)
            t = min(len(avail), n_active)
            tau = np.partition(ub[avail], len(avail) - t)[len(avail) - t]
            stale = avail[(ub[avail] >= tau) & (stamp[avail] < m)]
            for s in np.unique(stamp[stale]):
                _catch_up(space, candidates, cen, ub, stamp, stale[stamp[stale] == s], int(s), m, tau)
            active = avail[ub[avail] >= tau]
            if len(active):
                break
        rows = candidates[active]
        zt = [np.ascontiguousarray(z[rows].T) for z in space.z]
        ha = None if space.h is None else space.h[rows]
        da = ub[active].copy()
        a1, b1 = acc[: len(active)], buf[: len(active)]
        while done < k:
            i = int(np.argmax(da))
            if not da[i] >= tau:
                break  # a stale candidate might win now: refresh
            j = int(candidates[active[i]])
            picks[done] = j
            done += 1
            cen[m] = j
            m += 1
            da[i] = -np.inf
            if done == k:
                break
            # Running-minimum update with the new centre (paper Alg. 1, d(x, B u L)).
            for bi, (w, z) in enumerate(zip(space.w, zt)):
                out = a1 if bi == 0 else b1
                np.matmul(w[j], z, out=out)
                np.maximum(out, 0.0, out=out)
                if not space.squared:
                    np.sqrt(out, out=out)
                if bi:
                    a1 += b1
            if ha is not None:
                a1 += ha
                a1 += space.h[j]
            np.minimum(da, a1, out=da)
        ub[active] = da
        stamp[active] = m
    return picks


# --- small helpers shared by the built-in strategies -------------------------------------------


def unlabelled_budget(pool, k: int) -> tuple[np.ndarray, int]:
    """The unlabelled region ids and the number of picks, min(k, #unlabelled) (0 for k <= 0)."""
    ids = pool.unlabelled_ids().astype(np.int64)
    return ids, max(0, min(int(k), len(ids)))


def require(pool, field: str, strategy: str, width: int | None = None) -> np.ndarray:
    """A PoolStats field the strategy declared in `needs`, checked for presence, shape and finiteness."""
    value = getattr(pool, field)
    if value is None:
        raise ValueError(f"strategy '{strategy}' needs PoolStats.{field}, which is None")
    value = np.asarray(value)
    r = pool.num_regions
    ok = value.shape[:1] == (r,) and (value.ndim == 1 if width is None else value.ndim == 2)
    if width is not None and width > 0:
        ok = ok and value.shape[1] == width
    if not ok:
        want = f"[{r}]" if width is None else f"[{r}, {width if width > 0 else 'F'}]"
        raise ValueError(f"strategy '{strategy}': PoolStats.{field} has shape {value.shape}, expected {want}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"strategy '{strategy}': PoolStats.{field} holds NaN or infinite values")
    return value
