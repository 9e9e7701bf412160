"""The benchmark's metrics, per episode, and their 95 % intervals over the held-out seeds.

All metrics are computed from a batch of episodes of one task (:class:`EpisodeBatch`), every
world of the batch one episode. The *team entropy* at step ``k`` is the mean over the robots
alive at ``k`` (not failed; robots not yet released count, holding their prior) of each robot's
belief entropy in bits (the sum over cells of the entropies of its cell marginals, Fig. 10/13).

``final_entropy_bits``
    Team entropy after the last step (lower is better).
``information_bits``
    Area between the prior and the entropy curve, per step: ``mean_{k=1..T} (H_0 - H_k)``, the
    information gathered over the episode, so early and late gains both count (higher is better).
``centralized_gap_bits``
    Final team entropy minus the cell-marginal entropy of the exact centralized posterior of the
    same observations (``exact.py``): what the distributed estimate loses (tasks with
    ``centralized=True``).
``distance_m``
    Mean over robots of the path length travelled while alive, metres.

Intervals are Student-t 95 % intervals of the mean over episodes; comparisons with the gradient
controller are paired (the same seeds, so the same ground truths and sensors): the interval of the
mean per-episode difference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

__all__ = ["METRICS", "EpisodeBatch", "episode_metrics", "interval", "summarize", "paired", "curve_band"]

#: metric name -> (higher is better, unit)
METRICS = {
    "final_entropy_bits": (False, "bits"),
    "information_bits": (True, "bits"),
    "centralized_gap_bits": (False, "bits"),
    "distance_m": (False, "m"),
}


@dataclass
class EpisodeBatch:
    """What a batch of ``E`` episodes of ``T`` steps recorded.

    Attributes
    ----------
    team_entropy : (E, T + 1) float64
        Team entropy from the reset on (module docstring).
    centralized_entropy : (E, T + 1) float64 or None
        The exact centralized posterior's cell-marginal entropy.
    distance : (E,) float64
        Mean path length of the robots, metres.
    seeds : list of int
    """

    team_entropy: np.ndarray
    centralized_entropy: np.ndarray | None
    distance: np.ndarray
    seeds: list


def episode_metrics(batch: EpisodeBatch) -> dict[str, np.ndarray]:
    """Every metric per episode: ``{name: (E,) float64}`` (``centralized_gap_bits`` when tracked)."""
    h = batch.team_entropy
    out = {
        "final_entropy_bits": h[:, -1].copy(),
        "information_bits": (h[:, :1] - h[:, 1:]).mean(axis=1),
        "distance_m": batch.distance.copy(),
    }
    if batch.centralized_entropy is not None:
        out["centralized_gap_bits"] = h[:, -1] - batch.centralized_entropy[:, -1]
    return out


def interval(values: np.ndarray, level: float = 0.95) -> dict[str, float]:
    """``{"mean", "ci_low", "ci_high"}``: a Student-t interval of the mean (NaN bounds for one value)."""
    v = np.asarray(values, dtype=np.float64)
    mean = float(v.mean())
    if len(v) < 2:
        return {"mean": mean, "ci_low": float("nan"), "ci_high": float("nan")}
    half = float(stats.t.ppf(0.5 + level / 2, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return {"mean": mean, "ci_low": mean - half, "ci_high": mean + half}


def summarize(per_episode: dict[str, np.ndarray]) -> dict[str, dict]:
    """:func:`interval` of every metric, with the per-episode values kept."""
    return {k: {**interval(v), "per_episode": np.asarray(v).tolist()} for k, v in per_episode.items()}


def paired(per_episode: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> dict[str, dict]:
    """Paired intervals of ``policy - reference`` per metric (the same seeds, in the same order)."""
    return {k: interval(np.asarray(v) - np.asarray(reference[k]))
            for k, v in per_episode.items() if k in reference}


def curve_band(curves: np.ndarray) -> dict[str, list]:
    """Pointwise :func:`interval` of ``(E, T + 1)`` curves: ``{"mean", "ci_low", "ci_high"}`` lists."""
    e = curves.shape[0]
    mean = curves.mean(axis=0)
    if e < 2:
        nan = np.full_like(mean, np.nan)
        return {"mean": mean.tolist(), "ci_low": nan.tolist(), "ci_high": nan.tolist()}
    half = stats.t.ppf(0.975, e - 1) * curves.std(axis=0, ddof=1) / np.sqrt(e)
    return {"mean": mean.tolist(), "ci_low": (mean - half).tolist(), "ci_high": (mean + half).tolist()}
