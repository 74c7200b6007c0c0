"""Rerun for every process: viewer options (no Rerun import), the palette, the recording stream and views."""
