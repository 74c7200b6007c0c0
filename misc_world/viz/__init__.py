"""The world's pictures: Rerun logging of a run and the PNG figure."""
