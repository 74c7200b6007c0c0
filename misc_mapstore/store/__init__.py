"""The ``misc-mapstore`` service (where a cell merges into the shared map) and its persistence."""
