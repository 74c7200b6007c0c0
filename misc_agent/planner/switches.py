"""Switches for the tests, read at every use: a test sets them on this module (each one's
comment says what it does); the product leaves them as they are."""

# True (tests): the searches run even where a shortcut from ``gridindex`` answered, and must agree with it
CHECK = False
# False (tests): ``Planner.step`` never takes ``_fast_step``, and plans every tick in full
FAST = True
# False (tests): searches memoised across ticks (``team._FreeMemo``) are made again every time
MEMO = True
