"""Commands that start runs: ``misc-sim`` (distributed or in-process), ``misc-ctl``, and ``misc-mapstore``
with the world's floor plans."""
