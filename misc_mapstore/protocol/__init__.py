"""The run protocol every process speaks: cells, the lattice, messages, the codec, the keys.

No Zenoh session code and no Rerun here."""
