"""Plots and tables for :mod:`baselines.ppo`: learning curves, entropy curves, result tables."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = [
    "plot_learning_curve", "plot_entropy_curves", "format_table", "write_results_csv", "write_curves_csv",
]


def _smooth(y: np.ndarray, k: int) -> np.ndarray:
    if len(y) < 2 or k < 2:
        return y
    k = min(k, len(y))
    c = np.cumsum(np.insert(y, 0, 0.0))
    head = c[1:k] / np.arange(1, k)
    return np.concatenate([head, (c[k:] - c[:-k]) / k])


def plot_learning_curve(rows, path: str | Path | None = None, title: str = "",
                        references: dict[str, dict] | None = None):
    """Episode reward and final entropy against agent-steps (raw dots, running mean).

    Parameters
    ----------
    rows : sequence of dict, or dict of str -> sequence of dict
        ``model.learning_curve`` or the rows of ``learning_curve.csv``; a dict of them
        (``{label: rows}``) draws several runs.
    path : str or Path, optional
        Save the figure there.
    title : str
    references : dict of str -> dict, optional
        :func:`evaluate` results (same env settings), drawn on the entropy panel as dashed
        lines at their ``mean_final_entropy_bits``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    runs = rows if isinstance(rows, dict) else {"": rows}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for n, (run, run_rows) in enumerate(runs.items()):
        t = np.array([float(r["timesteps"]) for r in run_rows])
        for ax, key in ((axes[0], "mean_reward"), (axes[1], "final_entropy_bits")):
            y = np.array([float(r[key]) for r in run_rows])
            if len(y):
                ax.plot(t, y, ".", ms=2.5, alpha=0.25, color=f"C{n}")
                ax.plot(t, _smooth(y, max(len(y) // 20, 1)), color=f"C{n}", lw=2,
                        label=run or None)
    for k, (name, res) in enumerate((references or {}).items()):
        axes[1].axhline(res["mean_final_entropy_bits"], ls="--", lw=1.2,
                        color=f"C{len(runs) + k}", label=f"{name} (eval)")
    for ax, label in ((axes[0], "episode reward per robot"),
                      (axes[1], "final belief entropy (bits)")):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        ax.set_xlabel("agent-steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title or "PPO (shared policy) learning curve")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


# --------------------------------------------------------------------------- evaluation


def format_table(results: dict[str, dict]) -> str:
    """A plain-text table: policy, mean reward +- std, final entropy +- std (bits)."""
    w = max([12, *map(len, results)])
    head = f"{'policy':<{w}} {'mean reward':>20} {'final entropy (bits)':>22} {'episodes':>9}"
    lines = [head, "-" * len(head)]
    for label, r in results.items():
        rew = f"{r['mean_reward']:.4f} ± {r['std_reward']:.4f}"
        ent = f"{r['mean_final_entropy_bits']:.3f} ± {r['std_final_entropy_bits']:.3f}"
        lines.append(f"{label:<{w}} {rew:>20} {ent:>22} {r['episodes']:>9}")
    return "\n".join(lines)


def plot_entropy_curves(results: dict[str, dict], path: str | Path | None = None,
                        title: str = ""):
    """Mean belief entropy over steps for every policy on one plot (+- one std band).

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.6, 4.0))
    for label, r in results.items():
        c = np.array(r["entropy_curves"], dtype=np.float64)
        m, s = c.mean(axis=0), c.std(axis=0)
        k = np.arange(len(m))
        (line,) = ax.plot(k, m, lw=2, label=f"{label} ({m[-1]:.2f} bits)")
        ax.fill_between(k, m - s, m + s, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("step")
    ax.set_ylabel("mean robot belief entropy (bits)")
    ax.set_title(title or "Entropy over the episode (same seeds for every policy)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig


def write_results_csv(results: dict[str, dict], path: str | Path) -> None:
    """``eval.csv``: a row per policy (means, stds, episodes, seeds, wall time)."""
    keys = ("policy", "mean_reward", "std_reward", "mean_final_entropy_bits",
            "std_final_entropy_bits", "episodes", "first_seed", "wall_time_s")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for label, r in results.items():
            w.writerow([label, r["mean_reward"], r["std_reward"], r["mean_final_entropy_bits"],
                        r["std_final_entropy_bits"], r["episodes"], r["seeds"][0],
                        r["wall_time_s"]])


def write_curves_csv(results: dict[str, dict], path: str | Path) -> None:
    """``eval_curves.csv``: a row per step, the mean and std of the entropy for every policy."""
    labels = list(results)
    curves = {k: np.array(results[k]["entropy_curves"], dtype=np.float64) for k in labels}
    n = min(c.shape[1] for c in curves.values())
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", *[f"{k}_{stat}" for k in labels for stat in ("mean", "std")]])
        for t in range(n):
            w.writerow([t, *[v for k in labels for v in (curves[k][:, t].mean(),
                                                        curves[k][:, t].std())]])


# --------------------------------------------------------------------------- command line
