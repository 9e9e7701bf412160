"""Loading and sharing a trained policy: SB3 models in memory, and a data-only file for trading.

Two formats, two purposes:

``model.zip`` (+ ``vecnormalize.pkl``)
    Stable-baselines3's own files, written by :func:`baselines.ppo.train` to **resume
    training**. Loading either unpickles Python objects (SB3's ``load`` uses cloudpickle for
    the spaces and schedules), which can run arbitrary code, so :func:`load_policy` reads them
    only with the explicit opt-in ``trust_pickle=True`` (``--trust-pickle`` on the command
    line): for files you made yourself. Without it they are refused, never a silent fallback.
``policy.npz`` (data only)
    What evaluation needs and nothing else, written beside ``model.zip`` by ``train`` (or by
    :func:`export_policy`): the actor MLP's weights and biases as arrays, the observation
    normalisation statistics (``mean``, ``var``, ``clip_obs``, ``epsilon``), and a JSON
    record of the architecture, the observation layout (names and slices) and the environment
    it was trained on as ``EnvSpec(...).to_dict()`` serialises it (the Scenario, every field,
    the partition as its polygons; every env option). :func:`load_data_policy`
    (:mod:`baselines.data_policy`) reads it with ``np.load(allow_pickle=False)`` and ``json`` only,
    into :class:`DataOnlyPolicy`, a numpy forward pass of the policy's deterministic action.
    The architecture is derived from the arrays, and a record that disagrees with them (layer
    count, widths, normalisation sizes, ``clip_obs``) is refused.

:func:`load_policy` is the one loader of a saved policy (the command line, ``ppo.evaluate``).
Every policy it returns has ``check(env)``, which refuses an env whose observation layout or
width is not the policy's and returns the policy: its factories bind it with
``policy.check(env)`` before the first action. A ``policy.npz`` compares its recorded layout; an
SB3 model its saved observation space (width, and where its ``[0, 1]``-bounded marginals lie).

The actor is SB3's ``MlpPolicy`` (``ActorCriticPolicy``): the flattened observation goes
through ``mlp_extractor.policy_net`` (``Linear`` layers, each followed by the activation,
``Tanh`` by default) and ``action_net`` (``Linear``); the deterministic action is the Gaussian's
mean ``action_net(latent)``, clipped to the action space ``[-1, 1]^2``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from infogather_env.env import observation_layout
from infogather_env.serialize import scenario_from_dict, scenario_to_dict

from .data_policy import (
    POLICY_FILE,
    DataOnlyPolicy,
    _env_observations,
    _normalize,  # noqa: F401 - re-exported (VecNormalize's formula, used by the tests)
    _SharedPolicy,
    _unit_bounded,
    export_policy,
    load_data_policy,
)

__all__ = [
    "SharedPPOPolicy",
    "DataOnlyPolicy",
    "load_policy",
    "policy_file",
    "load_data_policy",
    "export_policy",
    "scenario_to_dict",
    "scenario_from_dict",
    "VECNORMALIZE_FILE",
    "POLICY_FILE",
]

VECNORMALIZE_FILE = "vecnormalize.pkl"


# --------------------------------------------------------------------------- SB3 in memory
class SharedPPOPolicy(_SharedPolicy):
    """A trained shared PPO model acting for every robot: ``.actions(observations)``.

    All agents' observations go through one batched, deterministic ``predict`` call.

    Parameters
    ----------
    model : stable_baselines3.PPO
    obs_rms : RunningMeanStd, optional
        ``VecNormalize`` observation statistics the model was trained with.
    clip_obs, epsilon : float
        ``VecNormalize``'s clipping and epsilon.
    """

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, epsilon: float = 1e-8):
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = clip_obs
        self.epsilon = epsilon

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """``(n, obs_size)`` raw observations -> ``(n, 2) float32`` deterministic actions.

        A centralized-critic model (``baselines.central_critic``) takes ``[obs, state()]``; its
        actor reads only ``obs``, so the state part is filled with zeros.
        """
        obs = np.asarray(obs, dtype=np.float32)
        width = self.model.observation_space.shape[0]
        actor_dim = getattr(self.model.policy, "actor_dim", width)
        if obs.ndim == 2 and obs.shape[1] == actor_dim < width:
            obs = np.concatenate([obs, np.zeros((len(obs), width - actor_dim), np.float32)], axis=1)
        if self.obs_rms is not None:
            obs = _normalize(obs, self.obs_rms.mean, self.obs_rms.var, self.epsilon, self.clip_obs)
        act, _ = self.model.predict(obs, deterministic=True)
        return np.clip(np.asarray(act, dtype=np.float32), -1.0, 1.0)

    def check(self, env) -> SharedPPOPolicy:
        """Refuse (``ValueError``) an env whose observation width or layout is not the model's.

        SB3 saves no layout, but its observation space holds the env's bounds
        (``infogather_env.env.observation_bounds``): the marginals are the entries bounded by
        ``[0, 1]`` between ``max_accuracy`` and ``n_neighbors``, so their count and place tell
        ``n_cells`` and ``n_values`` apart even where the width is the same (10 cells x V = 2
        and 6 cells x V = 4 both give 40 inputs). A centralized critic's space is
        ``[obs, state()]``: its actor's first ``actor_dim`` entries are compared.

        Returns the policy itself, so ``policy.check(env)`` can be a policy factory's result.
        """
        space = self.model.observation_space
        width = int(getattr(self.model.policy, "actor_dim", space.shape[0]))
        sc, shape, low, high = _env_observations(env)
        lay = observation_layout(sc.n_cells, sc.n_values)
        if shape != (width,):
            raise ValueError(f"policy: observation layout does not match the env (the model "
                             f"takes {width} inputs, env: shape {shape})")
        region = slice(lay["marginals"].start, lay["cell_offsets"].stop)
        mine = _unit_bounded(np.asarray(space.low)[:width], np.asarray(space.high)[:width], region)
        if not np.array_equal(mine, _unit_bounded(low, high, region)):
            raise ValueError(
                f"policy: observation layout does not match the env (the model's observation "
                f"space bounds {int(mine.sum())} entries by [0, 1] where the env has its "
                f"{sc.n_cells} cells x {sc.n_values - 1} marginals, slice "
                f"{lay['marginals'].start}:{lay['marginals'].stop})"
            )
        return self

    @classmethod
    def from_model(cls, model) -> SharedPPOPolicy:
        """Wrap a model in memory with the ``VecNormalize`` statistics of its env, if any."""
        env = model.get_env()
        rms = getattr(env, "obs_rms", None) if getattr(env, "norm_obs", False) else None
        return cls(model, rms, getattr(env, "clip_obs", 10.0), getattr(env, "epsilon", 1e-8))


def policy_file(path: str | Path, trust_pickle: bool = False) -> Path:
    """The file a saved policy is loaded from; pickled artefacts only with ``trust_pickle``.

    Parameters
    ----------
    path : str or Path
        ``policy.npz``; SB3's ``model.zip`` (or another file SB3 wrote); or a folder, which
        means its ``policy.npz`` when present, else its ``model.zip``.
    trust_pickle : bool
        Allow SB3's files, whose loading unpickles (runs code from the file).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        No such file; or a pickled artefact without ``trust_pickle=True``, before anything of
        it is read.
    """
    if not isinstance(trust_pickle, (bool, np.bool_)):
        raise ValueError(f"trust_pickle: must be True or False, got {trust_pickle!r}")
    path = Path(path)
    if path.is_dir():
        if (path / POLICY_FILE).exists():
            return path / POLICY_FILE
        if not (path / "model.zip").exists():
            raise ValueError(f"policy: {str(path)!r} holds neither {POLICY_FILE} nor model.zip")
        path = path / "model.zip"
    if not path.exists():
        raise ValueError(f"policy: no saved policy at {str(path)!r}")
    if path.suffix == ".npz":
        return path
    if not trust_pickle:
        raise ValueError(
            f"policy: {str(path)!r} is a stable-baselines3 file (with the {VECNORMALIZE_FILE} "
            f"beside it): loading it unpickles, which can run code from the file. Load a "
            f"{POLICY_FILE} (data only), or pass --trust-pickle (trust_pickle=True) for files "
            "you made yourself"
        )
    return path


def load_policy(path: str | Path, trust_pickle: bool = False):
    """A saved policy: the data-only ``policy.npz``, or (opt-in) SB3's ``model.zip``.

    The one loader of a saved policy. Bind the result to the env it acts in with
    ``policy.check(env)``, which refuses another observation layout or width.

    Parameters
    ----------
    path : str or Path
        ``policy.npz`` (read without pickle: :func:`load_data_policy`), SB3's ``model.zip``
        (with ``vecnormalize.pkl`` from its folder when there), or a folder (its ``policy.npz``
        if present, else its ``model.zip``): :func:`policy_file`.
    trust_pickle : bool
        Needed for SB3's files: **they are unpickled**, so only for files you made yourself.
        A ``policy.npz`` never unpickles, whatever this says.

    Returns
    -------
    DataOnlyPolicy or SharedPPOPolicy
    """
    path = policy_file(path, trust_pickle)
    if path.suffix == ".npz":
        return load_data_policy(path)
    return _load_sb3(path)


def _load_sb3(path: Path) -> SharedPPOPolicy:
    """SB3's zip and the ``vecnormalize.pkl`` beside it (both unpickled: trusted files only)."""
    from .vec_env import require_rl

    require_rl()
    import pickle

    from stable_baselines3 import PPO

    stats = path.parent / VECNORMALIZE_FILE
    try:
        model = PPO.load(path, device="cpu")
        vn = None
        if stats.exists():
            with open(stats, "rb") as f:
                vn = pickle.load(f)
        rms = vn.obs_rms if vn is not None and vn.norm_obs else None
    except Exception as err:  # whatever a damaged file makes SB3 or pickle raise
        raise ValueError(f"policy: {str(path)!r} (or the {VECNORMALIZE_FILE} beside it) could "
                         f"not be loaded ({type(err).__name__}: {err})") from None
    if rms is None:
        return SharedPPOPolicy(model)
    width = model.observation_space.shape
    if np.shape(rms.mean) != width or np.shape(rms.var) != width:
        raise ValueError(f"policy: {str(stats)!r} holds statistics of shape "
                         f"{np.shape(rms.mean)}, the model takes {width}")
    return SharedPPOPolicy(model, rms, vn.clip_obs, vn.epsilon)
