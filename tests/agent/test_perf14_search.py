"""The yield test asked through ``neighbourhood.RivalIndex`` (rivals by bands of rows) against the loop
over every rival (``_someone_nearer``), ties included; and A* given up with ``give_up`` against the
search made again without the trip-price cap (what ``_far_work`` did before)."""

from __future__ import annotations

import random

from test_planner_memo import _random_ctx

from misc_agent.planner.neighbourhood import RivalIndex, _someone_nearer


def test_rival_index_answers_as_the_loop_over_every_rival():
    rng = random.Random(1414)
    asked = yes = ties = 0
    for _ in range(400):
        rows, cols = rng.choice(((5, 5), (40, 70), (300, 300), (1000, 1000)))
        # clustered positions: many rivals at the same distance as us (ties to the lower id)
        cr, cc, spread = rng.randrange(rows), rng.randrange(cols), rng.choice((2, 10, 1000))

        def pos(rows=rows, cols=cols, cr=cr, cc=cc, spread=spread):
            return (min(rows - 1, max(0, cr + rng.randint(-spread, spread))),
                    min(cols - 1, max(0, cc + rng.randint(-spread, spread))))

        ids = [str(k) for k in range(rng.choice((1, 3, 20, 300)))]
        me = rng.choice(ids + ["0", "99"])
        # rivals as ``rivals()`` gives them: robots at work and goals (an id twice), maybe our own id
        rivals = [(rng.choice(ids), pos()) for _ in range(rng.choice((1, 2, 8, 64, 255)))]
        slack = rng.choice((1.0, 1, 1.5, 0.5, 2, 0.75, 0.0, -1.0, 1e-9, float("inf"), 3.0))
        here = pos()
        idx = RivalIndex(rivals, me, here, slack)
        for _ in range(40):
            cell = pos()
            if rng.random() < 0.3:  # a cell as far from us as from some rival
                r = rng.choice(rivals)[1]
                cell = (min(rows - 1, max(0, (r[0] + here[0]) // 2)), here[1])
            want = _someone_nearer(cell, here, rivals, me, slack)
            assert idx.nearer(cell) == want, (cell, here, rivals, me, slack)
            asked += 1
            yes += want
            mine = abs(here[0] - cell[0]) + abs(here[1] - cell[1])
            ties += any((abs(p[0] - cell[0]) + abs(p[1] - cell[1])) * slack == mine for _, p in rivals)
    assert 0.1 * asked < yes < 0.9 * asked
    assert ties > 500


def test_astar_given_up_goes_on_as_the_search_made_again_without_the_cap():
    # ``_far_work`` asks ``_reachable`` where the capped A* gives up; where that says no, the search
    # goes on without the cap: the answer of A* made again without ``refused``
    rng = random.Random(1415)
    gave_up = went_on = 0
    for _ in range(600):
        ctx = _random_ctx(rng)
        n = ctx.rows * ctx.cols
        goals = {rng.randrange(n) for _ in range(rng.randint(1, 5))}
        aim = min(goals)
        unknown = rng.random() < 0.3
        avoid = rng.random() < 0.5
        refused = (rng.randint(1, 3), rng.choice((2.0, 4.0, 8.0, 20.0)))
        capped = ctx._astar(aim, goals, avoid, unknown, refused)
        calls = []
        stop = ctx._astar(aim, goals, avoid, unknown, refused, lambda calls=calls: calls.append(1) or True)
        assert stop == capped and len(calls) == (capped is False)
        on = ctx._astar(aim, goals, avoid, unknown, refused, lambda: False)
        assert on == ctx._astar(aim, goals, avoid, unknown)
        gave_up += capped is False
        went_on += capped is False and bool(on)
    assert gave_up > 30 and went_on > 10
