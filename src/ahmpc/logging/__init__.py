"""Episode recordings: ``scene`` (what a plant draws, library-free primitives) and ``rerun`` (the only rerun writer)."""
