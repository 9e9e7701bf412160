"""Training callbacks of :func:`baselines.ppo.train`: the learning curve, checkpoints, a progress bar.

Stable-baselines3 is imported only inside :func:`make_callbacks`.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

__all__ = ["make_callbacks", "torch_threads", "check_checkpoint_every"]


def check_checkpoint_every(checkpoint_every) -> int | None:
    """``None`` or a positive integer number of agent-steps; anything else is a ValueError."""
    if checkpoint_every is None:
        return None
    if (isinstance(checkpoint_every, bool)
            or not isinstance(checkpoint_every, (int, np.integer)) or checkpoint_every < 1):
        raise ValueError(
            f"checkpoint_every: must be a positive number of agent-steps, got {checkpoint_every!r}"
        )
    return int(checkpoint_every)


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Run a block with ``n`` torch threads, then restore the previous count.

    A 64x64 MLP on a handful of observations is fastest on one thread; with more, a busy
    2-core machine spends milliseconds per ``predict`` in thread hand-offs.
    """
    import torch

    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def make_callbacks(out: Path | None, checkpoint_every: int | None, num_envs: int, n_agents: int,
                   total: int, progress: bool):
    """Learning-curve recorder, optional checkpoints and a tqdm progress bar.

    Parameters
    ----------
    out : Path, optional
        Checkpoints go to ``out / "checkpoints"``.
    checkpoint_every : int, optional
        Agent-steps between checkpoints.
    num_envs : int
        Slots of the VecEnv (``n_envs * n_agents``).
    n_agents : int
        Robots per env copy: the slots ``j * n_agents ...`` belong to copy ``j``.
    total : int
        Agent-steps the progress bar counts to.
    progress : bool

    Returns
    -------
    (LearningCurve, list of BaseCallback, bool)
        The curve recorder (``.rows``), every callback, and whether SB3's own (rich) bar is used.
    """
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class LearningCurve(BaseCallback):
        """One row per finished episode of an env copy: mean per-robot return, final entropy."""

        def __init__(self):
            super().__init__()
            self.rows: list[dict] = []

        def _on_step(self) -> bool:
            finished: dict[int, list] = {}
            for i, info in enumerate(self.locals["infos"]):
                ep = info.get("episode")
                if ep is not None:
                    finished.setdefault(i // n_agents, []).append(ep)
            for _, eps in sorted(finished.items()):
                finals = [e["final_entropy_bits"] for e in eps]
                self.rows.append({
                    "timesteps": int(self.num_timesteps),
                    "episode": len(self.rows),
                    "mean_reward": float(np.mean([e["r"] for e in eps])),
                    "final_entropy_bits": (
                        float(np.nanmean(finals)) if np.isfinite(finals).any() else np.nan
                    ),
                })
            return True

    class TqdmBar(BaseCallback):
        """A tqdm bar over agent-steps, rounded up to whole rollouts (SB3's bar needs rich)."""

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="step", desc="PPO", smoothing=0.05)

        def _on_step(self) -> bool:
            self.bar.update(num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    curve = LearningCurve()
    cbs = [curve]
    checkpoint_every = check_checkpoint_every(checkpoint_every)
    if checkpoint_every:
        if out is None:
            raise ValueError("checkpoint_every: needs out= (checkpoints go to out/checkpoints)")
        cbs.append(CheckpointCallback(
            save_freq=max(checkpoint_every // num_envs, 1),
            save_path=str(out / "checkpoints"),
            name_prefix="model",
            save_vecnormalize=True,
        ))
    use_sb3_bar = False
    if progress:
        try:
            import rich  # noqa: F401

            use_sb3_bar = True
        except ImportError:
            cbs.append(TqdmBar())
    return curve, cbs, use_sb3_bar
