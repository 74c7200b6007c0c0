"""The Zenoh world process (``misc-world``): a thin shell around the world core."""
