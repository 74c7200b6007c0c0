"""Property tests of the shared-map lattice: replicas converge whatever the delivery order."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from misc_mapstore.protocol.lattice import (
    COVERED,
    OBSTACLE,
    PLANNED,
    UNKNOWN,
    CellState,
    Delta,
    Grid,
    Replica,
    Snapshot,
)

ROWS, COLS = 6, 7
writes = st.lists(
    st.tuples(st.integers(0, ROWS - 1), st.integers(0, COLS - 1), st.integers(0, 3)), min_size=0, max_size=8
).map(tuple)


@st.composite
def histories(draw, max_writers=3, max_deltas=8):
    """Deltas of a few writers, each numbered 1..n."""
    out = []
    for w in draw(st.lists(st.sampled_from(["1", "2", "3", "robot-4"]), min_size=1, max_size=max_writers, unique=True)):
        n = draw(st.integers(1, max_deltas))
        out.extend(Delta(w, s, draw(writes)) for s in range(1, n + 1))
    return out


@st.composite
def deliveries(draw, deltas):
    """One replica's delivery: every delta at least once, in any order, some duplicated and delayed."""
    order = list(deltas)
    order += draw(st.lists(st.sampled_from(deltas), max_size=len(deltas)))  # duplicates
    order = draw(st.permutations(order))
    # delays: move a few deltas to the very end
    delayed = draw(st.lists(st.integers(0, len(order) - 1), max_size=3, unique=True))
    late = [order[i] for i in delayed]
    return [d for i, d in enumerate(order) if i not in set(delayed)] + late


def reference(deltas) -> np.ndarray:
    ref = np.zeros((ROWS, COLS), dtype=np.uint8)
    for d in deltas:
        for r, c, s in d.cells:
            ref[r, c] = max(ref[r, c], s)
    return ref


def max_seqs(deltas) -> dict[str, int]:
    out: dict[str, int] = {}
    for d in deltas:
        out[d.writer] = max(out.get(d.writer, 0), d.seq)
    return out


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_three_replicas_converge(data):
    deltas = data.draw(histories())
    replicas = [Replica(ROWS, COLS) for _ in range(3)]
    for rep in replicas:
        before = rep.grid.array.copy()
        for d in data.draw(deliveries(deltas)):
            rep.apply(d)
            now = rep.grid.array
            assert (now >= before).all(), "a cell decreased"
            before = now.copy()
    a, b, c = replicas
    assert a.grid == b.grid == c.grid
    assert a.versions == b.versions == c.versions == max_seqs(deltas)
    assert (a.grid.array == reference(deltas)).all()
    assert a.holds(max_seqs(deltas))


@settings(max_examples=100, deadline=None)
@given(deltas=histories())
def test_apply_is_idempotent_and_reports_changes(deltas):
    rep = Replica(ROWS, COLS)
    for d in deltas:
        before = rep.grid.array.copy()
        changed = rep.apply(d)
        after = rep.grid.array.copy()
        assert rep.apply(d) == []  # second time changes nothing
        assert (rep.grid.array == after).all()
        diff = {(int(r), int(c)) for r, c in zip(*np.nonzero(before != after), strict=True)}
        assert {(r, c) for r, c, _ in changed} == diff
        last = {(r, c): s for r, c, s in changed}  # a cell raised twice in one delta is listed twice
        for (r, c), s in last.items():
            assert after[r, c] == s


@settings(max_examples=150, deadline=None)
@given(deltas=histories(), data=st.data())
def test_version_vector_with_gaps(deltas, data):
    """versions[w] is the contiguous prefix; deltas ahead of a gap are held and fold in later."""
    received = data.draw(st.lists(st.sampled_from(deltas), max_size=len(deltas)))
    rep = Replica(ROWS, COLS)
    for d in received:
        rep.apply(d)
    got = {(d.writer, d.seq) for d in received}
    for w in {d.writer for d in deltas}:
        n = 0
        while (w, n + 1) in got:
            n += 1
        assert rep.versions.get(w, 0) == n
        for d in deltas:
            if d.writer == w:
                assert rep.has(w, d.seq) == ((w, d.seq) in got)
        assert rep.holds({w: n})
        assert not rep.holds({w: n + 1})
    assert rep.holds({})
    # fill every gap: the vector reaches the top of each writer
    for d in deltas:
        rep.apply(d)
    assert rep.versions == max_seqs(deltas)
    assert rep._ahead == {}


@settings(max_examples=120, deadline=None)
@given(deltas=histories(), data=st.data())
def test_merge_snapshot(deltas, data):
    """A replica that merges another's snapshot, then gets the rest, equals one that got everything."""
    split = data.draw(st.integers(0, len(deltas)))
    first, rest = deltas[:split], deltas[split:]
    a = Replica(ROWS, COLS)
    for d in first:
        a.apply(d)
    b = Replica(ROWS, COLS)
    # b already holds some of the rest (possibly ahead of a gap) before it merges the snapshot
    early = data.draw(st.lists(st.sampled_from(rest), max_size=3)) if rest else []
    for d in early:
        b.apply(d)
    snap = a.snapshot()
    assert isinstance(snap, Snapshot)
    assert (snap.array() == a.grid.array).all()
    before = b.grid.array.copy()
    n = b.merge_snapshot(snap)
    assert n == int(np.count_nonzero(before != b.grid.array))
    assert (b.grid.array >= before).all()
    assert b.merge_snapshot(snap) == 0  # idempotent
    for w, s in a.versions.items():
        assert b.versions.get(w, 0) >= s
    for d in rest:
        b.apply(d)
    full = Replica(ROWS, COLS)
    for d in deltas:
        full.apply(d)
    assert b.grid == full.grid
    assert b.versions == full.versions
    # the snapshot is a copy: later writes to a do not change it
    a.apply(Delta("zz", 1, ((0, 0, 3),)))
    assert snap.cells[0] == reference(first)[0, 0]


def test_snapshot_size_mismatch_and_bad_cells():
    rep = Replica(3, 3)
    with pytest.raises(ValueError):
        rep.merge_snapshot(Snapshot(3, 4, bytes(12)))
    for bad in [((3, 0, 1),), ((0, -1, 1),), ((0, 0, 4),), ((0, 0, -1),)]:
        with pytest.raises(ValueError):
            rep.apply(Delta("1", 1, bad))
    assert rep.versions == {} and rep.grid.count(UNKNOWN) == 9
    # a bad delta is not applied in part
    with pytest.raises(ValueError):
        rep.apply(Delta("1", 1, ((0, 0, 3), (9, 9, 3))))
    assert rep.grid.get(0, 0) == UNKNOWN and not rep.has("1", 1)


def test_order_and_grid_basics():
    assert UNKNOWN < PLANNED < OBSTACLE < COVERED
    assert [int(s) for s in CellState] == [0, 1, 2, 3]
    g = Grid(2, 3)
    assert g.apply([(0, 1, PLANNED), (0, 1, OBSTACLE), (0, 1, PLANNED)]) == [(0, 1, PLANNED), (0, 1, OBSTACLE)]
    assert g.get(0, 1) == OBSTACLE and g.array[0, 1] == OBSTACLE
    assert g.raise_cell(0, 1, COVERED) and not g.raise_cell(0, 1, PLANNED)
    assert g.copy() == g and g.copy() is not g
    with pytest.raises(ValueError):
        Grid(0, 3)
    with pytest.raises(ValueError):
        Grid(1, 2, b"\x00\x04")
    with pytest.raises(ValueError):
        g.merge_array(np.zeros((3, 3), dtype=np.uint8))
