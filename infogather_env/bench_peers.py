"""``python -m infogather_env.bench_peers``: the peer environments of ``infogather bench --peers``.

The functions live in :mod:`infogather_env.bench.peers`; their names stay importable here.
"""

from .bench.peers import (
    PEERS,
    bench_pursuit,
    bench_simple_spread,
    bench_transport,
    format_table,
    main,
    newest_module,
    peer_rows,
)

__all__ = ["PEERS", "newest_module", "bench_pursuit", "bench_simple_spread", "bench_transport",
           "peer_rows", "format_table", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
