"""One episode from the command line: ``infogather run SCENARIO --policy gradient --steps N``.

:func:`run_command` builds the env (``render_mode="rgb_array"`` unless ``--no-gif``), runs the
policy with a progress bar, prints a summary table and writes in ``--out DIR``:

``entropy.png``
    Fig. 10 style: each robot thin grey, the mean bold, the centralized reference dashed.
``episode.csv``
    A row a step, ``k = 0 .. N`` (``N + 1`` rows after the header; row 0 is the state after
    ``reset``): ``step, mean_entropy_bits, centralized_entropy_bits, mean_reward,
    entropy_bits_robot_0, ...``. ``mean_reward`` is the mean over the robots of the reward
    received on the step that ended at ``k`` (empty at ``k = 0``); ``centralized_entropy_bits``
    is empty with ``--no-centralized``.
``episode.npz``
    The :class:`~infogather_env.rollout.EpisodeLog` (``EpisodeLog.load`` reads it).
``episode.gif``, ``frame.png``
    The animation (at most ``MAX_GIF_FRAMES`` frames, evenly subsampled, always with the first
    and the last) and the last frame; not written with ``--no-gif``.
"""

from __future__ import annotations

import csv
import math
import os
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["run_command", "write_csv", "write_gif", "prepare_out", "MAX_GIF_FRAMES"]

MAX_GIF_FRAMES = 100
_GIF_FRAME_MS = 100


def _probe(d: Path) -> str:
    """Empty if a file can be created in ``d``, else why not.

    Creating a file is the only check that holds for every user: ``os.access`` says yes to root
    in a directory without write permission on a read-only file system.
    """
    probe = d / f".probe.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except OSError as err:
        return err.strerror or type(err).__name__
    os.close(fd)
    os.unlink(probe)
    return ""


def prepare_out(path, subdirs: Sequence[str] = (), missing_ok_readonly: bool = False) -> bool:
    """Create an output directory (and ``subdirs``) and check that files can be written there.

    Parameters
    ----------
    path : str or Path
    subdirs : sequence of str
        Subdirectories to create (and check) inside ``path``.
    missing_ok_readonly : bool
        Return False for an existing read-only directory instead of raising.

    Returns
    -------
    bool
        True when writable; False only with ``missing_ok_readonly``.

    Raises
    ------
    ValueError
        ``path`` is a file, cannot be created, or (without ``missing_ok_readonly``) is read-only.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out: {path} is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"out: cannot create the directory {path}: "
                         f"{err.strerror or type(err).__name__}") from None
    for d in [path] + [path / s for s in subdirs]:
        if d.exists() and not d.is_dir():
            raise ValueError(f"out: {d} is a file, not a directory")
        why = _probe(d) if d.exists() else ""
        if not why and not d.exists():
            try:
                d.mkdir()
            except OSError as err:
                why = err.strerror or type(err).__name__
        if why:
            if missing_ok_readonly:
                return False
            raise ValueError(f"out: cannot write in {d}: {why}")
    return True


def write_csv(log, path) -> Path:
    """Write an episode's numbers, a row a step (see the module docstring).

    Parameters
    ----------
    log : EpisodeLog
        ``entropy_bits`` (T + 1, n_robots), ``rewards`` (T, n_robots), optional
        ``centralized_entropy_bits`` (T + 1,).
    path : str or Path

    Returns
    -------
    Path
    """
    path = Path(path)
    ent = log.entropy_bits
    nr = ent.shape[1]
    mean = log.mean_entropy_bits
    central = log.centralized_entropy_bits
    with np.errstate(invalid="ignore"):
        rewards = [None] + [_nanmean(r) for r in log.rewards]

    def fmt(x) -> str:
        return "" if x is None or not np.isfinite(x) else repr(float(x))

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "mean_entropy_bits", "centralized_entropy_bits", "mean_reward"]
                   + [f"entropy_bits_robot_{i}" for i in range(nr)])
        for k in range(ent.shape[0]):
            w.writerow([k, fmt(mean[k]), fmt(None if central is None else central[k]),
                        fmt(rewards[k])] + [fmt(v) for v in ent[k]])
    return path


def _nanmean(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    return float(np.mean(x[np.isfinite(x)])) if np.isfinite(x).any() else None


def write_gif(frames, path, max_frames: int = MAX_GIF_FRAMES, frame_ms: int = _GIF_FRAME_MS) -> Path:
    """Write frames as a looping GIF with Pillow, subsampled to at most ``max_frames``.

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8
    path : str or Path
    max_frames : int
        The first and the last frame are always kept.
    frame_ms : int
        Duration of a frame (the last one is held four times as long).

    Returns
    -------
    Path
    """
    from PIL import Image

    frames = list(frames)
    if not frames:
        raise ValueError("frames: nothing to write")
    keep = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round())
    images = [Image.fromarray(np.asarray(frames[int(i)], dtype=np.uint8)) for i in keep]
    durations = [frame_ms] * len(images)
    durations[-1] = 4 * frame_ms
    path = Path(path)
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0,
                   optimize=True)
    return path


def _summary_table(log, wall: float) -> str:
    nb = log.n_neighbors
    central = log.centralized_entropy_bits
    rows = [
        ("steps", f"{log.n_steps}"),
        ("initial mean entropy", f"{log.mean_entropy_bits[0]:.3f} bits"),
        ("final mean entropy", f"{log.mean_entropy_bits[-1]:.3f} bits"),
        ("centralized final entropy",
         "-" if central is None else f"{central[-1]:.3f} bits"),
        ("mean reward", f"{np.nanmean(log.rewards):.4f}" if log.n_steps else "-"),
        ("neighbours min / max", f"{int(np.nanmin(nb))} / {int(np.nanmax(nb))}"),
        ("wall time", f"{wall:.2f} s"),
        ("steps / s", f"{log.n_steps / wall:.2f}" if wall > 0 else "-"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run_command(args, policy_factory: Callable) -> int:
    """``infogather run SCENARIO --policy P --steps N --seed S --out DIR [--set F=V ...]``.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``overrides`` (``FIELD=VALUE`` strings), ``policy`` (its name, for the
        progress bar), ``steps``, ``seed``, ``out``, ``no_gif``, ``centralized``.
    policy_factory : callable
        ``(env, seed=None) -> policy``; called with ``seed=args.seed``.

    Returns
    -------
    int
        0 on success.

    Raises
    ------
    ValueError
        Bad arguments or an ``--out`` that cannot be written, before the episode starts.
    """
    from tqdm import tqdm

    from .env import InfoGatherEnv
    from .plots import plot_entropy
    from .rollout import run_episode
    from .scenarios import get, parse_overrides

    overrides = parse_overrides(args.overrides)
    for name, low in (("steps", 1), ("seed", 0)):
        val = getattr(args, name)
        if isinstance(val, bool) or not isinstance(val, int) or val < low:
            raise ValueError(f"--{name}: must be an integer >= {low}, got {val!r}")
    get(args.scenario, **overrides)  # names a bad field before anything is written
    out = Path(args.out)
    prepare_out(out)
    gif = not args.no_gif
    env = InfoGatherEnv(
        scenario=args.scenario, max_cycles=args.steps,
        render_mode="rgb_array" if gif else None,
        centralized_reference=bool(args.centralized), **overrides,
    )
    policy = policy_factory(env, seed=args.seed)
    sc = env.scenario
    desc = f"{args.scenario} {args.policy} n_pi={sc.n_consensus_rounds}"
    try:
        with tqdm(total=args.steps, desc=desc, unit="step") as bar:
            t0 = time.perf_counter()
            log = run_episode(
                env, policy, seed=args.seed, progress=bar.update, render=gif,
                render_every=math.ceil((args.steps + 1) / MAX_GIF_FRAMES),
            )
            wall = time.perf_counter() - t0
        log.meta["scenario"] = args.scenario
        print(_summary_table(log, wall))
        title = f"{args.scenario}, {type(policy).__name__}, $n_\\pi = {sc.n_consensus_rounds}$"
        plot_entropy(log, out / "entropy.png", title=title)
        written = [out / "entropy.png", write_csv(log, out / "episode.csv"),
                   log.save(out / "episode.npz")]
        if gif:
            from PIL import Image

            written.append(write_gif(log.frames, out / "episode.gif"))
            Image.fromarray(log.frames[-1]).save(out / "frame.png")
            written.append(out / "frame.png")
    finally:
        env.close()
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
