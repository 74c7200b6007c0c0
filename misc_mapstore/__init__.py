"""misc_mapstore."""
