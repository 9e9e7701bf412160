"""A native TorchRL multi-agent environment over the vector engine (the optional ``[torchrl]`` extra).

:class:`InfoGatherTorchEnv` is a TorchRL ``EnvBase`` with ``batch_size = [num_envs]`` whose
robots form one agent group, ``"robots"``, in TorchRL's multi-agent conventions (those of its
VMAS env): per-robot entries have shape ``[num_envs, n_robots, ...]``.

| key | shape | meaning |
|---|---|---|
| ``("robots", "observation")`` | ``[B, n_r, obs_dim]`` float32 | the single env's (``observation_layout``) |
| ``("robots", "action")`` | ``[B, n_r, 2]`` float32 in [-1, 1] | velocity, fraction of ``max_speed`` |
| ``("robots", "reward")`` | ``[B, n_r, 1]`` float32 | the env's (``reward=``, ``team_reward=``) |
| ``("robots", "done" | "terminated" | "truncated")`` | ``[B, n_r, 1]`` bool | per robot |
| ``"done"``, ``"terminated"``, ``"truncated"`` | ``[B, 1]`` bool | the world's episode ended |
| ``"state"`` | ``[B, state_dim]`` float32 | the world's global state, for centralized critics |

It translates the arrays of :class:`~infogather_env.vector_env.InfoGatherVectorEnv` and adds
nothing to them. The vector env resets an ended world in the same step (same-step autoreset);
this env returns that world's *last* observation and state from the step (``final_observation``,
``final_state``) with ``done = True``, as TorchRL expects, and hands out the new episode's first
observation when TorchRL then calls ``reset`` with that world in ``"_reset"``. Seeding:
``set_seed(s)`` then ``reset()`` seeds world ``k`` with ``s + k`` (the vector env's rule), so
world ``k`` equals ``parallel_env(...)`` reset with seed ``s + k``.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .faces import NUM_ENVS, SCENARIO
from .infogather_v0 import vector_env
from .spec import EnvSpec
from .validation import check_seed

__all__ = ["InfoGatherTorchEnv", "GROUP"]

GROUP = "robots"


class InfoGatherTorchEnv(EnvBase):
    """``num_envs`` worlds as one TorchRL env with the agent group ``"robots"`` (module docstring).

    Parameters
    ----------
    num_envs : int
        Worlds stepped together (``batch_size = [num_envs]``).
    scenario : str or Scenario
    device : str or torch.device
        Where the tensors live (the simulation runs on the CPU in numpy).
    spec : EnvSpec, optional
        The worlds' definition (``num_envs`` is the spec's), in place of ``num_envs``,
        ``scenario`` and ``**overrides``; ``env.spec`` is it either way.
    **overrides
        Env options and Scenario fields, as ``infogather_v0.vector_env``.
    """

    def __init__(self, num_envs: int = NUM_ENVS, scenario=SCENARIO, device="cpu", *,
                 spec: EnvSpec | None = None, **overrides):
        self._venv = vector_env(num_envs, scenario=scenario, spec=spec, **overrides)
        self.spec = self._venv.spec
        super().__init__(device=device, batch_size=torch.Size([self._venv.num_envs]))
        self.scenario = self._venv.scenario
        self.n_robots = self.scenario.n_robots
        self._seed: int | None = None
        # the last step's returned observations and state: for the worlds it reset (``_pending``)
        # these are the new episodes' first, handed out when TorchRL resets those worlds
        self._fresh: np.ndarray | None = None
        self._fresh_state: np.ndarray | None = None
        self._pending = np.zeros(self._venv.num_envs, dtype=bool)
        self._make_specs()

    def _make_specs(self) -> None:
        b, n = self._venv.num_envs, self.n_robots
        obs_box, act_box, state_box = (self._venv.single_observation_space,
                                       self._venv.single_action_space, self._venv.single_state_space)
        dev = self.device

        def bounded(box, lead):
            low = torch.as_tensor(np.broadcast_to(box.low, (*lead, *box.shape)).copy())
            high = torch.as_tensor(np.broadcast_to(box.high, (*lead, *box.shape)).copy())
            return Bounded(low=low, high=high, shape=(*lead, *box.shape), dtype=torch.float32, device=dev)

        def flags(shape):
            return Categorical(n=2, shape=shape, dtype=torch.bool, device=dev)

        self.full_observation_spec = Composite(
            {GROUP: Composite({"observation": bounded(obs_box, (b, n))}, shape=(b, n), device=dev),
             "state": bounded(state_box, (b,))},
            shape=(b,), device=dev,
        )
        self.full_action_spec = Composite(
            {GROUP: Composite({"action": bounded(act_box, (b, n))}, shape=(b, n), device=dev)},
            shape=(b,), device=dev,
        )
        self.full_reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=(b, n, 1), device=dev)}, shape=(b, n), device=dev)},
            shape=(b,), device=dev,
        )
        robot_done = {k: flags((b, n, 1)) for k in ("done", "terminated", "truncated")}
        self.full_done_spec = Composite(
            {**{k: flags((b, 1)) for k in ("done", "terminated", "truncated")},
             GROUP: Composite(robot_done, shape=(b, n), device=dev)},
            shape=(b,), device=dev,
        )

    # ------------------------------------------------------------------ translation
    def _tensor(self, array, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array), dtype=dtype, device=self.device)

    def _out(self, obs, state, reward=None, robot_term=None, robot_trunc=None, ended=None):
        b, n = self._venv.num_envs, self.n_robots
        zeros_r = np.zeros((b, n), dtype=bool)
        robot_term = zeros_r if robot_term is None else robot_term
        robot_trunc = zeros_r if robot_trunc is None else robot_trunc
        ended = np.zeros(b, dtype=bool) if ended is None else ended
        world_term = ended & robot_term.all(axis=1)
        group = {
            "observation": self._tensor(obs),
            "done": self._tensor((robot_term | robot_trunc)[..., None], torch.bool),
            "terminated": self._tensor(robot_term[..., None], torch.bool),
            "truncated": self._tensor(robot_trunc[..., None], torch.bool),
        }
        if reward is not None:
            group["reward"] = self._tensor(reward[..., None])
        return TensorDict(
            {
                GROUP: TensorDict(group, batch_size=(b, n), device=self.device),
                "state": self._tensor(state),
                "done": self._tensor(ended[:, None], torch.bool),
                "terminated": self._tensor(world_term[:, None], torch.bool),
                "truncated": self._tensor((ended & ~world_term)[:, None], torch.bool),
            },
            batch_size=(b,), device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None and self._seed is None:
            mask = mask.reshape(-1).cpu().numpy().astype(bool)
            if mask.any() and self._pending[mask].all():  # the vector env reset them in the last step
                self._pending &= ~mask
                return self._out(self._fresh.copy(), self._fresh_state.copy())
        obs, _ = self._venv.reset(seed=self._seed)
        self._seed = None
        self._pending[:] = False
        self._fresh, self._fresh_state = obs, self._venv.state()
        return self._out(obs, self._fresh_state)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        obs, rewards, term, trunc, infos = self._venv.step(action)
        state = self._venv.state()
        ended = np.asarray(infos["_final"], dtype=bool)
        self._fresh, self._fresh_state, self._pending = obs, state, ended.copy()
        if ended.any():  # report the ended episodes' last step; their resets wait for _reset
            obs = np.where(ended[:, None, None], infos["final_observation"], obs)
            state = np.where(ended[:, None], infos["final_state"], state)
        return self._out(obs, state, rewards, term, trunc, ended)

    def _set_seed(self, seed: int | None) -> None:
        self._seed = check_seed(seed)

    def state_array(self) -> np.ndarray:
        """Every world's global state now: ``(num_envs, state_dim)`` float32."""
        return self._venv.state()

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Close the vector env."""
        self._venv.close()
        super().close(raise_if_closed=raise_if_closed)
