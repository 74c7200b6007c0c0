"""The offline baseline: multi-robot coverage with the map known in advance (pure functions).

What a user with a map would run, against which MISC (which has no map) is judged:

1. ``divide``: the coverable cells are divided into K connected regions grown from the robots'
   starts, balanced by cell count: DARP's iterative division with additive weights (a multi-source
   growth in which each start joins at its own step, later for a region over its share, earlier
   for one under it; labels follow the growth's search tree, so every region is connected), then
   hand-overs of border cells (with what only they join, e.g. a room behind its door) from the
   largest region to a neighbour.
2. ``cover_path``: each region covered from its robot's start by a greedy boustrophedon-like walk:
   step to an uncovered cell of the region next to the robot, the one with the fewest uncovered
   region neighbours first (it hugs what is done, as a sweep does), straight on before a turn;
   with none beside it, the shortest path (over any free cell) to the nearest uncovered cell of the
   region.
3. ``offline_plan``: both, measured as MISC is measured: moves (forward steps), repetition =
   (summed moves - cells) / cells, makespan in ticks with turns counted (a quarter turn one tick,
   a reversal two, from the heading MISC's robots start with).  Robots never meet one another here
   (the paths are not coordinated in time), which favours the baseline.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from misc_mapstore.protocol.cells import Cell, robot_order
from misc_world.floorplan.plan import FloorPlan

_STEPS = ((-1, 0), (0, 1), (1, 0), (0, -1))  # N E S W, headings 0..3


@dataclass(frozen=True)
class OfflineResult:
    regions: dict[str, frozenset[Cell]]
    paths: dict[str, list[Cell]]  # each from the robot's start, every cell it enters in order
    ticks: dict[str, int]  # moves plus turns, per robot
    cells: int  # coverable cells
    complete: bool

    @property
    def total_moves(self) -> int:
        return sum(len(p) - 1 for p in self.paths.values())

    @property
    def makespan(self) -> int:
        return max(self.ticks.values(), default=0)

    @property
    def idle(self) -> int:
        """Robot-ticks before the makespan with the robot's own path done."""
        mk = self.makespan
        return sum(mk - t for t in self.ticks.values())

    @property
    def region_sizes(self) -> dict[str, int]:
        return {r: len(c) for r, c in self.regions.items()}


def neighbours(plan: FloorPlan, cell: Cell) -> list[Cell]:
    """Free 4-neighbours a robot can drive to (thin walls respected)."""
    r, c = cell
    out = []
    for dr, dc in _STEPS:
        n = (r + dr, c + dc)
        if plan.in_bounds(n) and not plan.blocked[n] and plan.can_move(cell, n):
            out.append(n)
    return out


def _bfs_dist(plan: FloorPlan, src: Cell) -> dict[Cell, int]:
    dist = {src: 0}
    q = deque([src])
    while q:
        c = q.popleft()
        d = dist[c] + 1
        for n in neighbours(plan, c):
            if n not in dist:
                dist[n] = d
                q.append(n)
    return dist


def _graph(plan: FloorPlan, starts: Mapping[str, Cell]) -> tuple[list[Cell], dict[Cell, int], list[list[int]]]:
    """The cells reachable from any start, their indices, and their drivable neighbours (indices)."""
    from misc_world.core.metrics import coverable_mask

    mask = coverable_mask(plan, list(starts.values()))
    cells = [(int(r), int(c)) for r, c in zip(*mask.nonzero(), strict=True)]
    index = {c: i for i, c in enumerate(cells)}
    adj = [[index[n] for n in neighbours(plan, c) if n in index] for c in cells]
    return cells, index, adj


def _grow(adj: list[list[int]], sources: list[int], join: list[int], allowed: bytearray) -> list[int]:
    """Multi-source breadth-first growth over ``allowed`` cells in which source ``r`` joins at step
    ``join[r]``: every cell takes the label of the cell it was reached from, so every label's cells
    are connected and hold their source (a source is never taken by another)."""
    label = [-1] * len(adj)
    lo = min(join)
    joins: dict[int, list[int]] = {}
    for r, s in enumerate(sources):
        label[s] = r
        joins.setdefault(join[r] - lo, []).append(r)
    layer: list[int] = []
    t = 0
    last = max(joins)
    while layer or t <= last:
        for r in joins.get(t, ()):
            layer.append(sources[r])
        nxt = []
        for i in layer:
            r = label[i]
            for j in adj[i]:
                if label[j] < 0 and allowed[j]:
                    label[j] = r
                    nxt.append(j)
        layer = nxt
        t += 1
    return label


def divide(plan: FloorPlan, starts: Mapping[str, Cell], iterations: int = 60) -> dict[str, frozenset[Cell]]:
    """K connected regions, one per start (containing it), covering every cell reachable from a
    start, balanced by cell count.  Deterministic.

    DARP's iterative division with additive weights: the regions are grown from the starts by a
    multi-source breadth-first growth in which start r joins at step ``bias[r]``; a region over its
    share gets a later start, one under it an earlier; the division with the smallest largest
    region is kept.  Then ``_hand_over`` balances what the weights cannot (a room behind a door
    goes whole)."""
    robots = sorted(starts, key=robot_order)
    if len(set(starts.values())) != len(robots):
        raise ValueError("two robots start in the same cell")
    for r in robots:
        if not plan.in_bounds(starts[r]) or plan.blocked[starts[r]]:
            raise ValueError(f"robot {r} starts in a blocked cell {starts[r]}")
    cells, index, adj = _graph(plan, starts)
    sources = [index[starts[r]] for r in robots]
    k = len(robots)
    allowed = bytearray([1]) * len(cells)
    target = len(cells) / k
    bias = [0.0] * k
    best_label, best_score = None, None
    step = max(2.0, target ** 0.5) / 2
    for _ in range(iterations if k > 1 else 1):
        label = _grow(adj, sources, [round(b) for b in bias], allowed)
        sizes = [0] * k
        for lab in label:
            sizes[lab] += 1
        score = (max(sizes), max(sizes) - min(sizes))
        if best_score is None or score < best_score:
            best_label, best_score = label, score
        if score[1] <= max(1, int(0.01 * target)):
            break
        for r in range(k):
            bias[r] += step * (sizes[r] - target) / target
        step = max(1.0, step * 0.97)
    assert best_label is not None
    label = _hand_over(adj, sources, list(best_label), k)
    out: dict[str, set[Cell]] = {r: set() for r in robots}
    for i, lab in enumerate(label):
        out[robots[lab]].add(cells[i])
    return {r: frozenset(c) for r, c in out.items()}


def _hand_over(adj: list[list[int]], sources: list[int], label: list[int], k: int, rounds: int = 40,
               tries: int = 16) -> list[int]:
    """Balance further: the largest region hands a border cell, with whatever of it that cell alone
    joins to its start (a room behind a door), to a neighbouring region, when that lowers the
    larger of the two; the farthest border cells from the start are tried first."""
    if k < 2:
        return label
    sizes = [0] * k
    for lab in label:
        sizes[lab] += 1
    for _ in range(rounds):
        big = max(range(k), key=lambda r: (sizes[r], -r))
        dist = _depths(adj, sources[big], label, big)
        border = sorted(((d, i) for i, d in dist.items()
                         if i != sources[big] and any(label[j] != big for j in adj[i])), reverse=True)
        best = None
        for _, i in border[:tries]:
            cut = _cut_off(adj, sources[big], label, big, i, dist)
            for o in sorted({label[j] for j in adj[i]} - {big}):
                new_max = max(sizes[big] - len(cut), sizes[o] + len(cut))
                if new_max < sizes[big] and (best is None or new_max < best[0]):
                    best = (new_max, o, cut)
        if best is None:
            break
        _, o, cut = best
        for i in cut:
            label[i] = o
        sizes[big] -= len(cut)
        sizes[o] += len(cut)
    return label


def _depths(adj: list[list[int]], root: int, label: list[int], r: int) -> dict[int, int]:
    dist = {root: 0}
    q = deque([root])
    while q:
        i = q.popleft()
        for j in adj[i]:
            if label[j] == r and j not in dist:
                dist[j] = dist[i] + 1
                q.append(j)
    return dist


def _cut_off(adj: list[list[int]], root: int, label: list[int], r: int, cell: int,
             members: dict[int, int]) -> list[int]:
    """``cell`` and the cells of region ``r`` (``members``) joined to its start only through it."""
    seen = {root, cell}
    q = deque([root])
    while q:
        i = q.popleft()
        for j in adj[i]:
            if label[j] == r and j not in seen:
                seen.add(j)
                q.append(j)
    seen.discard(cell)
    return [i for i in members if i not in seen]


def cover_path(plan: FloorPlan, region: frozenset[Cell] | set[Cell], start: Cell, heading: int = 0,
               graph: tuple | None = None) -> list[Cell]:
    """A 4-adjacent walk from ``start`` through every cell of ``region`` (greedy, see the module).
    ``graph``: ``_graph``'s (cells, index, adjacency) of the free cells, to share between regions."""
    if start not in region:
        raise ValueError(f"start {start} not in its region")
    cells, index, adj = graph if graph is not None else _graph(plan, {"1": start})
    left = bytearray(len(cells))
    for c in region:
        left[index[c]] = 1
    cur = index[start]
    left[cur] = 0
    remaining = len(region) - 1
    out = [cur]
    h = heading

    def direction(i: int, j: int) -> int:
        (r0, c0), (r1, c1) = cells[i], cells[j]
        return _STEPS.index((r1 - r0, c1 - c0))

    turn_cost = (0, 1, 2, 1)
    while remaining:
        best = None
        for j in adj[cur]:
            if left[j]:
                d = direction(cur, j)
                key = (sum(left[m] for m in adj[j]), turn_cost[(d - h) % 4], d)
                if best is None or key < best[0]:
                    best = (key, j, d)
        if best is not None:
            _, j, h = best
            left[j] = 0
            remaining -= 1
            out.append(j)
            cur = j
            continue
        # the nearest uncovered cell of the region, over any free cell
        prev = {cur: -1}
        q = deque([cur])
        goal = -1
        while q and goal < 0:
            i = q.popleft()
            for j in adj[i]:
                if j not in prev:
                    prev[j] = i
                    if left[j]:
                        goal = j
                        break
                    q.append(j)
        if goal < 0:
            raise ValueError(f"{remaining} region cells unreachable from {cells[cur]}")
        trip = []
        i = goal
        while i != cur:
            trip.append(i)
            i = prev[i]
        trip.reverse()
        for j in trip:
            h = direction(cur, j)
            if left[j]:
                left[j] = 0
                remaining -= 1
            out.append(j)
            cur = j
    return [cells[i] for i in out]


def path_ticks(path: list[Cell], heading: int) -> int:
    """Ticks to drive ``path``: one a move, one a quarter turn, two a reversal."""
    ticks, h = 0, heading
    for a, b in zip(path, path[1:], strict=False):
        d = _STEPS.index((b[0] - a[0], b[1] - a[1]))
        turn = (d - h) % 4
        ticks += 1 + (2 if turn == 2 else (1 if turn else 0))
        h = d
    return ticks


def offline_plan(plan: FloorPlan, starts: Mapping[str, Cell]) -> OfflineResult:
    """Divide, cover, measure (see the module)."""
    from misc_world.core.metrics import coverable_mask
    from misc_world.floorplan.starts import start_heading

    regions = divide(plan, starts)
    graph = _graph(plan, starts)
    paths, ticks = {}, {}
    for r, reg in regions.items():
        h = start_heading(plan, starts[r])
        paths[r] = cover_path(plan, reg, starts[r], h, graph)
        ticks[r] = path_ticks(paths[r], h)
    mask = coverable_mask(plan, list(starts.values()))
    cells = int(mask.sum())
    seen = {c for p in paths.values() for c in p}
    complete = all(mask[c] for c in seen) and len(seen) >= cells
    return OfflineResult(regions, paths, ticks, cells, complete)


__all__ = ["OfflineResult", "divide", "cover_path", "path_ticks", "offline_plan", "neighbours"]
