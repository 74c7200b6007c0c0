"""The pure world core: membership, one tick, metrics; no I/O."""
