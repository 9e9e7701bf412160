"""figures: the plotting functions work headless and draw what they are given."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from infogather_env import figures, plots, scenarios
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


def test_plot_snapshots_draws_the_disk_graph_links():
    """The green links are consensus.disk_graph's, also where rounding decides a pair at the radius."""
    from matplotlib.collections import LineCollection

    from infogather_env import consensus

    # robots 0 and 1 are 7.770116850412122 apart by np.linalg.norm, but their squared distance is
    # above the radius squared: the engine does not link them (robots 1 and 2 are linked)
    pos = np.array([[[4.348999931723383, 7.480579390302146], [6.526828432972257, 0.02190800136118476],
                     [14.0, 0.0], [np.nan, np.nan]]])
    radius = 7.770116850412122
    for r in (radius, 7.6):
        fig = figures.plot_snapshots(pos, scenarios.get("indoor").partition, [0], comm_radius=r)
        (links,) = [c for c in fig.axes[0].collections if isinstance(c, LineCollection)]
        drawn = {tuple(sorted(map(tuple, np.round(seg, 12).tolist()))) for seg in links.get_segments()}
        adj = consensus.disk_graph(pos[0, :3], r)
        expect = {tuple(sorted(map(tuple, np.round(pos[0, [i, j]], 12).tolist())))
                  for i, j in zip(*np.nonzero(np.triu(adj, 1)))}
        assert drawn == expect and len(expect) == 1


def _grid_rows():
    """A two-field summary: entropy = 10 - k * radius / robots, CI +/- 0.5."""
    rows = []
    for radius in (1.5, 4.0):
        for robots in (3, 5):
            for k in range(4):
                m = 10.0 - k * radius / robots
                rows.append({"comm_radius": radius, "n_robots": robots, "step": k,
                             "mean_entropy_bits": m, "ci_low": m - 0.5, "ci_high": m + 0.5,
                             "mean_degree": robots * radius / 10})
    return rows


def test_plot_sweep_facets_by_the_other_grid_fields(tmp_path):
    rows = _grid_rows()
    fig = figures.plot_sweep(rows, tmp_path / "grid.png")
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in panels] == ["comm_radius = 1.5", "comm_radius = 4.0"]
    for ax, radius in zip(panels, (1.5, 4.0)):
        assert [ln.get_label() for ln in ax.lines] == ["n_robots = 3", "n_robots = 5"]
        assert np.allclose(ax.lines[1].get_ydata(), [10.0 - k * radius / 5 for k in range(4)])
    fig = figures.plot_sweep(rows, hue="comm_radius")
    assert [ax.get_title() for ax in fig.axes if ax.get_visible()] == ["n_robots = 3", "n_robots = 5"]
    with pytest.raises(ValueError, match="hue"):
        figures.plot_sweep(rows, hue="n_values")


def test_plot_final_draws_the_last_step_against_a_field(tmp_path):
    rows = _grid_rows()
    fig = plots.plot_final(rows, x="comm_radius", hue="n_robots", path=tmp_path / "final.png")
    ax = fig.axes[0]
    assert [c.get_label() for c in ax.containers] == ["n_robots = 3", "n_robots = 5"]
    line = ax.containers[1].lines[0]
    assert np.allclose(line.get_xdata(), [1.5, 4.0])
    assert np.allclose(line.get_ydata(), [10.0 - 3 * 1.5 / 5, 10.0 - 3 * 4.0 / 5])
    fig = plots.plot_final(rows, x="n_robots", metric="mean_degree", step=0)
    assert np.allclose(fig.axes[0].lines[0].get_ydata(), [0.45, 0.75])
    with pytest.raises(ValueError, match="x"):
        plots.plot_final(rows, x="step")
    with pytest.raises(ValueError, match="metric"):
        plots.plot_final(rows, x="n_robots", metric="speed")


def test_load_summary_reads_back_any_grid(tmp_path):
    rows = _grid_rows() + [{"comm_radius": 1.5, "n_robots": 3, "step": 4, "mean_entropy_bits": 1.0,
                            "ci_low": 0.5, "ci_high": 1.5, "mean_degree": float("nan")}]
    path = tmp_path / "summary.csv"
    cols = list(rows[0])
    path.write_text(",".join(cols) + "\n" + "\n".join(
        ",".join("" if isinstance(r[c], float) and np.isnan(r[c]) else str(r[c]) for c in cols)
        for r in rows) + "\n")
    back = plots.load_summary(path)
    assert back[:-1] == rows[:-1] and np.isnan(back[-1]["mean_degree"])
    assert plots.grid_fields(back) == ["comm_radius", "n_robots"]


def test_old_figure_imports_still_work():
    from infogather_env import paper
    from infogather_env.figures import fig10, fig13, load_summary, plot_entropy

    assert fig10 is paper.fig10 and fig13 is paper.fig13
    assert plot_entropy is plots.plot_entropy and load_summary is plots.load_summary
    with pytest.raises(AttributeError):
        figures.fig12  # noqa: B018


def _imports(path, own_level=1):
    """Modules of the package and top-level packages a module imports (at any depth).

    A subpackage (a directory) imports what its files import; inside it, ``own_level = 2``
    relative imports reach the package, shallower ones its own files (not counted).
    """
    import ast

    if path.is_dir():
        return set().union(*(_imports(p, 2) for p in path.rglob("*.py")))
    tree = ast.parse(path.read_text())
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and ast.unparse(block.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")
                   for n in ast.walk(block)}  # imports for annotations only: not run, no cycle
    found = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom):
            if 0 < node.level < own_level:
                continue
            if node.level:
                found.add(node.module.split(".")[0] if node.module else None)
                found.update(a.name for a in node.names if not node.module)
            else:
                found.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            found.update(a.name.split(".")[0] for a in node.names)
    return found - {None}


def test_layers_no_cycles_and_nothing_imports_baselines():
    from pathlib import Path

    pkg = Path(plots.__file__).parent
    modules = {p.stem: p for p in pkg.glob("*.py")}
    modules.update({p.parent.name: p.parent for p in pkg.glob("*/__init__.py")})
    graph = {m: sorted(i for i in _imports(p) if i in modules and i != m) for m, p in modules.items()}
    importers = sorted(m for m, p in modules.items() if "baselines" in _imports(p))
    assert importers == [], importers  # policies and commands come by entry points (registry)
    for low in ("plots", "rollout", "env", "sweep", "runner", "bench"):  # below the paper drivers
        assert "paper" not in graph[low] and "figures" not in graph[low] and "cli" not in graph[low]
    state = {}

    def visit(m, stack):
        if state.get(m) == "done":
            return
        assert state.get(m) != "open", f"import cycle: {' -> '.join(stack + [m])}"
        state[m] = "open"
        for n in graph[m]:
            visit(n, stack + [m])
        state[m] = "done"

    for m in graph:
        visit(m, [])
