"""Tools over any backend: verify, repair, convert, relabel, statistics and the replay check."""
