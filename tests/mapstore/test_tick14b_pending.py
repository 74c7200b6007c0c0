"""``Replica.apply_pending`` (an agent's relayed deltas applied in one loop) against ``apply_checked`` one
delta at a time: the same grid, version vector, changed writes and leftovers, whatever the order,
duplicates, gaps and deltas already held ahead of a gap."""

import random

from misc_mapstore.protocol.lattice import Replica


def _reference(rep: Replica, writer: str, top: int, pending: dict, changed: list) -> int:
    """What ``MapClient._drain`` did before: ``apply_checked`` per delta, the prefix read back each time."""
    n = 0
    have = rep.versions.get(writer, 0)
    while have < top:
        cells = pending.pop(have + 1, None)
        if cells is None:
            break
        changed += rep.apply_checked(writer, have + 1, cells)
        n += 1
        have = rep.versions.get(writer, 0)
    return n


def test_apply_pending_matches_apply_checked_one_by_one():
    rng = random.Random(14)
    for trial in range(300):
        rows, cols = 6, 7
        fast, ref = Replica(rows, cols), Replica(rows, cols)
        deltas = {w: {q: tuple((rng.randrange(rows), rng.randrange(cols), rng.randrange(4))
                               for _ in range(rng.randrange(4)))
                      for q in range(1, 9)} for w in ("a", "b")}
        for rep in (fast, ref):  # some deltas held already: in the prefix, or ahead of a gap (apply_checked)
            for w in deltas:
                for q in sorted(random.Random(trial).sample(range(1, 9), 3)):
                    rep.apply_checked(w, q, deltas[w][q])
        for _ in range(4):
            for w in deltas:
                offered = {q: deltas[w][q] for q in rng.sample(range(1, 9), rng.randrange(9))}
                top = rng.randrange(10)
                pf, pr = dict(offered), dict(offered)
                cf, cr = [], []
                assert fast.apply_pending(w, top, pf, cf) == _reference(ref, w, top, pr, cr)
                assert (cf, pf) == (cr, pr)
                assert fast.versions == ref.versions and fast._ahead == ref._ahead
                assert fast.grid == ref.grid
        # every delta offered once more, in any order, to the end: both converge to the same map
        for rep in (fast, ref):
            for w in deltas:
                rep.apply_pending(w, 8, dict(deltas[w]), [])
        assert fast.grid == ref.grid and fast.versions == ref.versions == {"a": 8, "b": 8}


def test_apply_pending_stops_at_a_gap_and_applies_nothing_beyond_top():
    rep = Replica(3, 3)
    pending = {1: ((0, 0, 3),), 2: ((0, 1, 1),), 4: ((0, 2, 2),)}
    changed: list = []
    assert rep.apply_pending("a", 1, pending, changed) == 1  # only what the tick names
    assert rep.versions == {"a": 1} and changed == [(0, 0, 3)] and set(pending) == {2, 4}
    assert rep.apply_pending("a", 9, pending, changed) == 1  # 3 missing: stops there
    assert rep.versions == {"a": 2} and set(pending) == {4} and rep.grid.get(0, 2) == 0
    assert rep.apply_pending("a", 2, {2: ((1, 1, 3),)}, changed) == 0  # held already: not applied again
    assert rep.grid.get(1, 1) == 0
