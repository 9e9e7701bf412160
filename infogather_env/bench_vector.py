"""``vector_env`` against the single env: kept importable here; see :mod:`infogather_env.bench.vector`.

``python -m infogather_env.bench_vector`` is ``python -m infogather_env.bench.vector``.
"""

from .bench.vector import breakdown, main, single_rate, vector_rate

__all__ = ["vector_rate", "single_rate", "breakdown", "main"]

if __name__ == "__main__":
    main()
