"""figures: the plotting functions work headless and draw what they are given."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from infogather_env import figures, scenarios
from infogather_env.rollout import EpisodeLog


def _log(T=8, nr=3, nw=10, central=True, seed=0):
    rng = np.random.default_rng(seed)
    ent = 10 - np.cumsum(rng.uniform(0, 0.5, (T + 1, nr)), axis=0)
    return EpisodeLog(
        entropy_bits=ent,
        positions=rng.uniform(0, 8, (T + 1, nr, 2)),
        rewards=rng.uniform(0, 1, (T, nr)),
        utilities=np.zeros((T + 1, nr)),
        n_neighbors=np.ones((T + 1, nr)),
        beta=np.ones((T + 1, nr)),
        centralized_entropy_bits=ent.min(axis=1) - 0.5 if central else None,
        truth=rng.integers(0, 2, (T + 1, nw)).astype(np.int8),
    )


def test_plot_entropy_one_and_many(tmp_path):
    fig = figures.plot_entropy(_log(), tmp_path / "one.png", title="one")
    assert isinstance(fig, Figure) and (tmp_path / "one.png").stat().st_size > 0
    ax = fig.axes[0]
    assert len(ax.lines) == 3 + 2  # three robots, the mean, the centralized reference
    logs = [_log(seed=s) for s in range(3)] + [_log(T=5, central=False, seed=9)]
    fig = figures.plot_entropy(logs)
    bold = [ln for ln in fig.axes[0].lines if ln.get_linewidth() > 2]
    assert len(bold) == 1
    y = bold[0].get_ydata()
    assert len(y) == 9
    expected = np.mean([lg.mean_entropy_bits[-1] for lg in logs[:3]])
    assert y[-1] == pytest.approx(expected)  # the short run stops counting after its end
    with pytest.raises(ValueError):
        figures.plot_entropy([])


def test_plot_sweep_rows_array_and_csv(tmp_path):
    rows = [
        {"n_consensus_rounds": nr, "step": k, "mean_entropy_bits": 10.0 - k * (1 + nr),
         "ci_low": 9.0 - k * (1 + nr), "ci_high": 11.0 - k * (1 + nr)}
        for nr in (0, 2) for k in range(4)
    ]
    fig = figures.plot_sweep(rows, tmp_path / "s.png")
    assert len(fig.axes[0].lines) == 2
    csv_path = tmp_path / "summary.csv"
    cols = list(rows[0])
    csv_path.write_text(",".join(cols) + "\n" + "\n".join(
        ",".join(str(r[c]) for c in cols) for r in rows) + "\n")
    assert figures.load_summary(csv_path) == rows
    fig2 = figures.plot_sweep(csv_path)
    assert np.allclose(fig2.axes[0].lines[1].get_ydata(), [r["mean_entropy_bits"] for r in rows[4:]])
    arr = np.array([tuple(r.values()) for r in rows],
                   dtype=[(c, "f8") for c in cols])
    assert len(figures.plot_sweep(arr).axes[0].lines) == 2


def test_plot_snapshots(tmp_path):
    sc = scenarios.get("indoor")
    log = _log()
    fig = figures.plot_snapshots(log, sc.partition, [0, 4, -1], tmp_path / "snap.png",
                                 comm_radius=3.0, sensor_radii=[2.0] * 3, trails=True)
    assert len(fig.axes) == 3
    assert fig.axes[2].get_title() == "$k = 8$"
    fig = figures.plot_snapshots(log.positions, sc.partition, [1])
    assert len(fig.axes) == 1
    with pytest.raises(ValueError, match="steps"):
        figures.plot_snapshots(log, sc.partition, [99])
