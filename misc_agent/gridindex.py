"""Grid-derived indexes the planner shares between its robots and keeps up to date incrementally.

Pure (no I/O): each index is a function of a grid's contents only, memoised.  ``for_grid(grid)``
returns the index of that grid brought up to date: the grid's bytes are compared with the copy
the index last saw (one ``memcmp`` when nothing changed, as between the robots of one lockstep tick);
changed cells are folded in one by one.  The lattice only raises cells, so a cell that went down
(a grid reused for another run) rebuilds the index from scratch.

``CoveredComponents``: the 4-connected components of the COVERED cells (union-find), and for each
component the number of (COVERED cell, neighbour) pairs whose neighbour is still work for a search
(state <= PLANNED).  ``touches(i)``: is work next to the component of cell ``i``?  It answers the
planner's ``any_work_left`` without walking the covered region cell by cell, when nothing of that
robot's own (a wall felt between two cells, a body, this tick's writes) touches the component.
"""

from __future__ import annotations

from array import array

import numpy as np

from misc_mapstore.protocol.lattice import COVERED, PLANNED, UNKNOWN, Grid

# more changed cells than this share of the grid at once (and at least ``REBUILD_MIN``):
# ``CoveredComponents.update`` rebuilds in numpy rather than folding them in one by one (about 4 us a
# cell against 0.15 us a grid cell, measured on a 1000 x 1000 office map)
REBUILD_SHARE = 1 / 30
REBUILD_MIN = 1000

# known free states (COVERED, PLANNED) -> 1, the others -> 0 (``bytes.translate``)
KNOWN_FREE = bytes(1 if v in (COVERED, PLANNED) else 0 for v in range(256))


def frontier_mask(a: np.ndarray) -> np.ndarray:
    """UNKNOWN cells 4-adjacent to a COVERED one, over the whole grid ``a`` (a new array)."""
    cov = a == COVERED
    near = np.zeros_like(cov)
    near[1:, :] |= cov[:-1, :]
    near[:-1, :] |= cov[1:, :]
    near[:, 1:] |= cov[:, :-1]
    near[:, :-1] |= cov[:, 1:]
    return (a == UNKNOWN) & near


def flat_isin(values: np.ndarray, members: np.ndarray, n: int) -> np.ndarray:
    """``np.isin(values, members)`` for flat cell indices ``0 <= i < n`` (int arrays), by a mask of the
    ``n`` cells; anything outside that range goes to ``np.isin``.  Also quicker on a grid's work cells,
    but mostly: ``np.isin`` imports ``numpy.ma`` on its first call (numpy 2), about 0.3 s of CPU in a
    process that compiles it from source (no bytecode cache), in the middle of a robot's tick."""
    if values.size == 0 or members.size == 0:
        return np.zeros(values.shape, dtype=bool)
    if int(values.min()) < 0 or int(values.max()) >= n or int(members.min()) < 0 or int(members.max()) >= n:
        return np.isin(values, members)
    mask = np.zeros(n, dtype=bool)
    mask[members] = True
    return mask[values]


class CoveredComponents:
    """Components of COVERED cells of a rows x cols grid, with the work pairs of each component."""

    __slots__ = ("rows", "cols", "state", "parent", "count", "size")

    def __init__(self, rows: int, cols: int) -> None:
        n = rows * cols
        self.rows, self.cols = rows, cols
        self.state = bytearray(n)  # the grid as this index last saw it
        self.parent = array("q", np.arange(n, dtype=np.int64).tobytes())
        self.count = array("q", bytes(8 * n))
        self.size = array("q", np.ones(n, dtype=np.int64).tobytes())

    def find(self, i: int) -> int:
        parent = self.parent
        r = i
        while parent[r] != r:
            r = parent[r]
        while parent[i] != r:  # path compression
            parent[i], i = r, parent[i]
        return r

    def touches(self, i: int) -> bool:
        """Is any cell next to the component of the COVERED cell ``i`` still work (state <= PLANNED)?"""
        return self.count[self.find(i)] > 0

    def _neighbours(self, i: int):
        cols = self.cols
        c = i % cols
        if i >= cols:
            yield i - cols
        if c != cols - 1:
            yield i + 1
        if i < len(self.state) - cols:
            yield i + cols
        if c != 0:
            yield i - 1

    def set_cell(self, i: int, v: int) -> None:
        """Raise cell ``i`` to state ``v`` (above its current state), keeping the pair counts."""
        state = self.state
        o = state[i]
        if v <= o:
            return
        count, find = self.count, self.find
        # the neighbours in ``_neighbours``' order (N, E, S, W), written out
        cols = self.cols
        c = i % cols
        nbrs = []
        if i >= cols:
            nbrs.append(i - cols)
        if c != cols - 1:
            nbrs.append(i + 1)
        if i < len(state) - cols:
            nbrs.append(i + cols)
        if c != 0:
            nbrs.append(i - 1)
        if o <= PLANNED < v:
            # ``i`` was work and is no longer: its pairs with covered neighbours go
            for j in nbrs:
                if state[j] == COVERED:
                    count[find(j)] -= 1
        state[i] = v
        if v != COVERED:
            return
        # ``i`` joins the covered cells: its own pairs, then union with the covered neighbours
        k = 0
        for j in nbrs:
            if state[j] <= PLANNED:
                k += 1
        count[i] = k
        parent, size = self.parent, self.size
        parent[i] = i
        size[i] = 1
        for j in nbrs:
            if state[j] != COVERED:
                continue
            a, b = find(i), find(j)
            if a == b:
                continue
            if size[a] < size[b]:
                a, b = b, a
            parent[b] = a
            size[a] += size[b]
            count[a] += count[b]

    def update(self, data: bytes | bytearray) -> bool:
        """Bring the index up to ``data`` (the grid's bytes); False when it was rebuilt from scratch
        (a cell went down, or so many cells changed that a rebuild is quicker)."""
        state = self.state
        if state == data:
            return True
        new = np.frombuffer(data, dtype=np.uint8)
        old = np.frombuffer(state, dtype=np.uint8)
        changed = np.flatnonzero(new != old)
        if len(changed) > max(REBUILD_MIN, REBUILD_SHARE * len(state)) or (new[changed] < old[changed]).any():
            self.rebuild(data)
            return False
        for i in changed.tolist():
            self.set_cell(i, data[i])
        return True

    def rebuild(self, data: bytes | bytearray) -> None:
        """The index of ``data`` from scratch, in numpy: runs of COVERED cells along each row, joined
        with the runs above and below them (union-find over runs), then every cell's parent is its
        component's first cell and each component's pairs are counted at once."""
        rows, cols = self.rows, self.cols
        n = rows * cols
        a = np.frombuffer(data, dtype=np.uint8).reshape(rows, cols)
        cov = a == COVERED
        start = cov.copy()
        start[:, 1:] &= ~cov[:, :-1]  # a run starts where the cell on its left is not covered
        flat_cov = cov.reshape(-1)
        run = np.cumsum(start.reshape(-1)) - 1  # run of each covered cell
        nruns = int(start.sum())
        up = (cov[1:, :] & cov[:-1, :]).reshape(-1)  # covered cells with a covered cell above
        below = np.flatnonzero(up) + cols
        top, bot = run[below - cols], run[below]
        if below.size:  # the same two runs side by side along a row: one pair
            keep = np.ones(below.size, dtype=bool)
            keep[1:] = (top[1:] != top[:-1]) | (bot[1:] != bot[:-1])
            top, bot = top[keep], bot[keep]
        par = list(range(nruns))

        def find(x: int) -> int:
            while par[x] != x:
                par[x] = par[par[x]]
                x = par[x]
            return x

        for x, y in zip(top.tolist(), bot.tolist(), strict=True):
            rx, ry = find(x), find(y)
            if rx != ry:
                par[max(rx, ry)] = min(rx, ry)
        comp = np.array([find(x) for x in range(nruns)], dtype=np.int64)  # run -> its component's first run
        first_cell = np.flatnonzero(start.reshape(-1))  # run -> its first cell
        cells = np.flatnonzero(flat_cov)
        root = first_cell[comp[run[cells]]]  # (runs in order: a component's first run has its first cell)
        parent = np.arange(n, dtype=np.int64)
        parent[cells] = root
        work = a <= PLANNED
        pairs_at = np.zeros((rows, cols), dtype=np.int64)  # work neighbours of each covered cell
        pairs_at[1:, :] += work[:-1, :]
        pairs_at[:-1, :] += work[1:, :]
        pairs_at[:, 1:] += work[:, :-1]
        pairs_at[:, :-1] += work[:, 1:]
        count = np.bincount(root, weights=pairs_at.reshape(-1)[cells], minlength=n).astype(np.int64)
        size = np.bincount(root, minlength=n)
        size[size == 0] = 1
        self.state = bytearray(data)
        self.parent = array("q", parent.tobytes())
        self.count = array("q", count.tobytes())
        self.size = array("q", size.astype(np.int64).tobytes())


# the last few grids' indexes (a strong reference to each grid keeps its id from being reused)
_CACHE: list[tuple[Grid, CoveredComponents]] = []
_CACHE_SIZE = 8


def covered_components(grid: Grid) -> CoveredComponents:
    """The up-to-date ``CoveredComponents`` of ``grid`` (memoised per grid object)."""
    hit = next((k for k, (g, _) in enumerate(_CACHE) if g is grid), None)
    if hit is None:
        _CACHE.insert(0, (grid, CoveredComponents(grid.rows, grid.cols)))
        del _CACHE[_CACHE_SIZE:]
    elif hit:
        _CACHE.insert(0, _CACHE.pop(hit))
    ix = _CACHE[0][1]
    ix.update(grid.data)
    return ix


def nearest(rr: np.ndarray, cc: np.ndarray, points) -> tuple[np.ndarray, np.ndarray]:
    """For each cell (``rr[k]``, ``cc[k]``): the Manhattan distance to the nearest of ``points``
    (cells, at least one) and that point's position in ``points`` (the first of equals).  Brute
    force in numpy, in blocks of about 256 k distances, in int16 when every coordinate fits."""
    pr = np.array([p[0] for p in points], dtype=np.int64)
    pc = np.array([p[1] for p in points], dtype=np.int64)
    m = len(rr)
    dist = np.empty(m, dtype=np.int64)
    who = np.empty(m, dtype=np.int64)
    if m == 0:
        return dist, who
    lo = min(int(rr.min()), int(cc.min()), int(pr.min()), int(pc.min()))
    hi = max(int(rr.max()), int(cc.max()), int(pr.max()), int(pc.max()))
    if lo >= 0 and hi < 1 << 13:  # distances below 2 ** 14: int16 holds every difference and sum
        rr, cc, pr, pc = (a.astype(np.int16) for a in (rr, cc, pr, pc))
    block = max(1, (1 << 18) // len(pr))
    for s in range(0, m, block):
        d = rr[s:s + block, None] - pr
        np.abs(d, out=d)
        e = cc[s:s + block, None] - pc
        np.abs(e, out=e)
        d += e
        w = d.argmin(axis=1)
        who[s:s + block] = w
        dist[s:s + block] = d[np.arange(len(w)), w]
    return dist, who


class WorkCells:
    """A grid's work cells for a search: PLANNED cells and frontiers (UNKNOWN cells next to a COVERED
    one), flat indices in order with their rows and columns; and, per tuple of cells (the robots at
    work, their goals), the nearest of them to each work cell (``nearest``)."""

    __slots__ = ("rows", "cols", "state", "idx", "rr", "cc", "planned", "_near", "_in_sight", "_free")

    def __init__(self, grid: Grid) -> None:
        self.rows, self.cols = grid.rows, grid.cols
        self.state = bytes(grid.data)
        a = grid.array
        self.idx = np.flatnonzero((a == PLANNED) | frontier_mask(a))
        self.rr, self.cc = np.divmod(self.idx, self.cols)
        self.planned = a.reshape(-1)[self.idx] == PLANNED  # the others are frontiers
        self._near: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._in_sight: float | None = None
        self._free: bytes | None = None

    def free(self) -> bytes:
        """Per flat index, 1 where the grid's cell is known free (COVERED or PLANNED): ``KNOWN_FREE``
        of its states, memoised (every robot of a tick with no writes of its own shares it)."""
        if self._free is None:
            self._free = self.state.translate(KNOWN_FREE)
        return self._free

    def in_sight(self) -> float:
        """PLANNED cells plus UNKNOWN cells next to a known free (COVERED or PLANNED) one."""
        if self._in_sight is None:
            a = np.frombuffer(self.state, dtype=np.uint8).reshape(self.rows, self.cols)
            known_free = (a == COVERED) | (a == PLANNED)
            near = np.zeros_like(known_free)
            near[1:, :] |= known_free[:-1, :]
            near[:-1, :] |= known_free[1:, :]
            near[:, 1:] |= known_free[:, :-1]
            near[:, :-1] |= known_free[:, 1:]
            self._in_sight = float(np.count_nonzero(a == PLANNED) + np.count_nonzero((a == UNKNOWN) & near))
        return self._in_sight

    def nearest(self, points: tuple[tuple[int, int], ...]) -> tuple[np.ndarray, np.ndarray]:
        """``nearest(rr, cc, points)`` for the work cells (``idx`` order), memoised per ``points``."""
        got = self._near.get(points)
        if got is None:
            got = nearest(self.rr, self.cc, points)
            if len(self._near) >= 8:
                self._near.pop(next(iter(self._near)))
            self._near[points] = got
        return got


_WORK: list[WorkCells] = []


def work_cells(grid: Grid) -> WorkCells:
    """The ``WorkCells`` of ``grid`` as it is now (memoised on the grid's contents)."""
    for w in _WORK:
        if w.rows == grid.rows and w.cols == grid.cols and w.state == grid.data:
            return w
    w = WorkCells(grid)
    _WORK.insert(0, w)
    del _WORK[4:]
    return w
