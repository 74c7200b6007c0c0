"""The pure world core: membership, one tick for every engine and clock (``run_tick``), metrics, the run
specification; no I/O."""
