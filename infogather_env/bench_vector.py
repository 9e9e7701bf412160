"""``python -m infogather_env.bench_vector``: ``vector_env`` against the single env.

The functions live in :mod:`infogather_env.bench.vector`; their names stay importable here.
"""

from .bench.vector import breakdown, main, single_rate, vector_rate

__all__ = ["vector_rate", "single_rate", "breakdown", "main"]

if __name__ == "__main__":
    main()
