"""bite's benchmarks: what coordination costs, against the transport's floor (``python -m bench``)."""
