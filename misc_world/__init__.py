"""misc_world."""
