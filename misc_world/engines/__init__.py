"""Body simulation behind one ``Engine`` protocol: the exact grid and the pymunk physics (where a bump is sensed)."""
