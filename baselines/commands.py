"""``infogather train`` and ``infogather eval``, registered in the ``infogather.commands`` entry points.

``infogather_env.cli`` builds their parsers through :data:`TRAIN` and :data:`EVAL` without
importing this package by name (``pyproject.toml``'s entry points).
"""

from __future__ import annotations

__all__ = ["TRAIN", "EVAL"]


# --------------------------------------------------------------------------- registered commands
class _Command:
    """A subcommand of ``infogather``: ``add_parser(subparsers, common)`` and ``run(args) -> int``.

    ``run`` imports :mod:`baselines.ppo_cli` (SB3 and torch) only when the command runs, so
    building the parser stays light.
    """

    def __init__(self, add_parser, name: str):
        self.add_parser, self._name = add_parser, name

    def run(self, args) -> int:
        """Run the command (``baselines.ppo_cli.train_command`` / ``eval_command``)."""
        from . import ppo_cli

        return getattr(ppo_cli, self._name)(args)


def _add_train_parser(sub, common) -> None:
    train = sub.add_parser("train", help="train PPO with one shared policy (SB3, engine or SuperSuit)")
    common.add_common(train)
    train.add_argument("--timesteps", type=int, default=100_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", default="runs/train")
    train.add_argument("--max-cycles", type=int, default=100)
    train.add_argument("--envs", type=int, default=2, help="vectorized env copies")
    train.add_argument("--num-envs", type=int, default=None, metavar="N",
                       help="worlds stepped together by the vector engine (replaces --envs)")
    train.add_argument("--tensorboard", action="store_true")
    train.add_argument("--reward", choices=("utility", "entropy_drop"), default="utility")
    train.add_argument("--checkpoint-every", type=int, default=None, metavar="STEPS",
                       help="save a checkpoint every STEPS agent-steps (a positive integer)")
    train.add_argument("--team-reward", action="store_true",
                       help="every robot gets the team's mean reward (env option team_reward)")
    train.add_argument("--centralized-critic", action="store_true",
                       help="MAPPO-style value function on the world's state() (engine only)")


def _add_eval_parser(sub, common) -> None:
    ev = sub.add_parser("eval", help="evaluate a saved model against baselines")
    common.add_common(ev, scenario=False)
    ev.add_argument("model", help="a trained policy (DIR/policy.npz, read without pickle; or "
                    "its folder; or SB3's model.zip, with --trust-pickle, for your own runs "
                    "only), or a baseline name")
    ev.add_argument("--scenario", default="indoor")
    ev.add_argument("--against", default="gradient,random,lawnmower")
    ev.add_argument("--episodes", type=int, default=5)
    ev.add_argument("--seed", type=int, default=1000)
    ev.add_argument("--max-cycles", type=int, default=100)
    ev.add_argument("--out", default=None, help="directory for the table and the plot")
    ev.add_argument("--reward", choices=("utility", "entropy_drop"), default="utility")
    common.add_trust_pickle(ev)


#: ``infogather train`` and ``infogather eval`` (``infogather.commands`` entry points)
TRAIN = _Command(_add_train_parser, "train_command")
EVAL = _Command(_add_eval_parser, "eval_command")
