"""Loading and sharing a trained policy: SB3 models in memory, and a data-only file for trading.

Two formats, two purposes:

``model.zip`` (+ ``vecnormalize.pkl``)
    Stable-baselines3's own files, written by :func:`baselines.ppo.train` to **resume
    training**. Loading them unpickles Python objects, which can run arbitrary code: load only
    files you made yourself.
``policy.npz`` (data only)
    What evaluation needs and nothing else, written beside ``model.zip`` by ``train`` (or by
    :func:`export_policy`): the actor MLP's weights and biases as arrays, the observation
    normalisation statistics (``mean``, ``var``, ``clip_obs``, ``epsilon``), and a JSON
    record of the observation layout (names and slices), the Scenario it was trained on
    (every field; the partition as its polygons) and the env options. :func:`load_data_policy`
    reads it with ``np.load(allow_pickle=False)`` and ``json`` only, into
    :class:`DataOnlyPolicy`, a numpy forward pass of the policy's deterministic action; it
    refuses a file whose layout does not match the env it is asked to act in.

The actor is SB3's ``MlpPolicy`` (``ActorCriticPolicy``): the flattened observation goes
through ``mlp_extractor.policy_net`` (``Linear`` layers, each followed by the activation,
``Tanh`` by default) and ``action_net`` (``Linear``); the deterministic action is the Gaussian's
mean ``action_net(latent)``, clipped to the action space ``[-1, 1]^2``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from infogather_env.env import observation_layout
from infogather_env.scenarios import Scenario
from infogather_env.world import Partition

__all__ = [
    "SharedPPOPolicy",
    "DataOnlyPolicy",
    "load_policy",
    "load_data_policy",
    "export_policy",
    "scenario_to_dict",
    "scenario_from_dict",
    "VECNORMALIZE_FILE",
    "POLICY_FILE",
]

VECNORMALIZE_FILE = "vecnormalize.pkl"
POLICY_FILE = "policy.npz"
FORMAT = "infogather-policy"
FORMAT_VERSION = 1
#: env options recorded with an exported policy (the rest of the env is its Scenario)
ENV_OPTIONS = ("max_cycles", "reward", "team_reward", "failures")
_ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}


# --------------------------------------------------------------------------- SB3 in memory
class _SharedPolicy:
    """One network for every robot: ``predict`` on stacked observations, ``actions`` on dicts."""

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def predict(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - every subclass has one
        """``(n, obs_size)`` raw observations -> ``(n, 2) float32`` deterministic actions."""
        raise NotImplementedError

    def actions(self, observations: dict) -> dict:
        """Map ``{agent: obs}`` to ``{agent: action}`` in ``[-1, 1]^2``."""
        agents = list(observations)
        if not agents:
            return {}
        act = self.predict(np.stack([observations[a] for a in agents]))
        return {a: act[k] for k, a in enumerate(agents)}

    def actions_batch(self, observations: np.ndarray) -> np.ndarray:
        """``(..., obs_size)`` observations (e.g. ``(W, n_r, obs_size)``) -> ``(..., 2) float32``."""
        obs = np.asarray(observations)
        return self.predict(obs.reshape(-1, obs.shape[-1])).reshape(*obs.shape[:-1], 2)


def _normalize(obs: np.ndarray, mean, var, epsilon: float, clip: float) -> np.ndarray:
    """``VecNormalize.normalize_obs``: ``clip((obs - mean) / sqrt(var + epsilon))``, as float32."""
    return np.clip((obs - mean) / np.sqrt(var + epsilon), -clip, clip).astype(np.float32)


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

    @classmethod
    def from_model(cls, model) -> SharedPPOPolicy:
        """Wrap a model in memory with the ``VecNormalize`` statistics of its env, if any."""
        env = model.get_env()
        rms = getattr(env, "obs_rms", None) if getattr(env, "norm_obs", False) else None
        return cls(model, rms, getattr(env, "clip_obs", 10.0), getattr(env, "epsilon", 1e-8))


def load_policy(path: str | Path):
    """A saved policy: the data-only ``policy.npz``, or SB3's ``model.zip``.

    Parameters
    ----------
    path : str or Path
        ``policy.npz`` (read without pickle: :func:`load_data_policy`), a ``.zip`` (SB3's
        model, with ``vecnormalize.pkl`` from its folder when there: **unpickled, so only
        for files you trust**), or a folder (its ``policy.npz`` if present, else its
        ``model.zip``).

    Returns
    -------
    DataOnlyPolicy or SharedPPOPolicy
    """
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE if (path / POLICY_FILE).exists() else path / "model.zip"
    if not path.exists():
        raise ValueError(f"policy: no saved policy at {str(path)!r}")
    if path.suffix == ".npz":
        return load_data_policy(path)
    return _load_sb3(path)


def _load_sb3(path: Path) -> SharedPPOPolicy:
    """SB3's zip and the ``vecnormalize.pkl`` beside it (both unpickled: trusted files only)."""
    from .vec_env import require_rl

    require_rl()
    import pickle

    from stable_baselines3 import PPO

    model = PPO.load(path, device="cpu")
    stats = path.parent / VECNORMALIZE_FILE
    if stats.exists():
        with open(stats, "rb") as f:
            vn = pickle.load(f)
        if vn.norm_obs:
            return SharedPPOPolicy(model, vn.obs_rms, vn.clip_obs, vn.epsilon)
    return SharedPPOPolicy(model)


# --------------------------------------------------------------------------- Scenario <-> JSON
def scenario_to_dict(sc: Scenario) -> dict:
    """Every Scenario field as JSON-ready values; the partition as its polygons."""
    out = {}
    for f in dataclasses.fields(sc):
        v = getattr(sc, f.name)
        if f.name == "partition":
            v = {"polygons": [np.asarray(p).tolist() for p in v.polygons]}
        elif isinstance(v, (tuple, list, np.ndarray)):
            v = np.asarray(v).tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        out[f.name] = v
    return out


def scenario_from_dict(d: dict) -> Scenario:
    """The Scenario :func:`scenario_to_dict` described (validated by ``Scenario``)."""
    d = dict(d)
    try:
        d["partition"] = Partition([np.asarray(p, dtype=np.float64)
                                    for p in d["partition"]["polygons"]])
    except (KeyError, TypeError) as err:
        raise ValueError(f"policy: the recorded scenario has no valid partition ({err})") from None
    for key in ("sensor_radii", "max_accuracy"):
        if isinstance(d.get(key), list):
            d[key] = tuple(d[key])
    for key in ("start", "arena"):
        if isinstance(d.get(key), list):
            d[key] = tuple(tuple(p) for p in d[key])
    known = {f.name for f in dataclasses.fields(Scenario)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"policy: the recorded scenario has unknown fields {sorted(unknown)}")
    return Scenario(**d)


# --------------------------------------------------------------------------- export
def _layout_json(n_cells: int, n_values: int) -> dict[str, list[int]]:
    return {k: [s.start, s.stop] for k, s in observation_layout(n_cells, n_values).items()}


def _actor_arrays(model) -> tuple[list[tuple[np.ndarray, np.ndarray]], str]:
    """The actor's ``(W, b)`` layers (hidden, then action_net) and the hidden activation."""
    import torch
    from stable_baselines3.common.torch_layers import FlattenExtractor

    pol = model.policy
    if not isinstance(pol.pi_features_extractor, FlattenExtractor):
        raise ValueError("policy: only MlpPolicy (a flatten features extractor) can be exported")
    if getattr(pol, "use_sde", False) or getattr(pol, "squash_output", False):
        raise ValueError("policy: state-dependent exploration / squashed outputs are not exported")
    layers, activation = [], None
    names = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}
    for module in pol.mlp_extractor.policy_net:
        if isinstance(module, torch.nn.Linear):
            layers.append(module)
        elif type(module) in names:
            if activation not in (None, names[type(module)]):
                raise ValueError("policy: mixed activations are not exported")
            activation = names[type(module)]
        else:
            raise ValueError(f"policy: cannot export a {type(module).__name__} layer")
    if not isinstance(pol.action_net, torch.nn.Linear):
        raise ValueError("policy: action_net must be a Linear layer")
    layers.append(pol.action_net)

    def arr(t):
        return t.detach().cpu().numpy().astype(np.float32)

    return [(arr(m.weight), arr(m.bias)) for m in layers], activation or "tanh"


def export_policy(model, path: str | Path, scenario: Scenario, env_options: dict | None = None,
                  vecnormalize=None) -> Path:
    """Write a trained model's actor as a data-only ``.npz`` (no pickle needed to read it).

    Parameters
    ----------
    model : stable_baselines3.PPO
        With SB3's ``MlpPolicy`` or :class:`baselines.central_critic.CentralCriticPolicy`
        (its actor only).
    path : str or Path
        The file (``.npz`` is appended when missing), or a folder (``folder/policy.npz``).
    scenario : Scenario
        The Scenario it was trained on (after overrides).
    env_options : dict, optional
        ``max_cycles``, ``reward``, ``team_reward``, ``failures`` it was trained with.
    vecnormalize : VecNormalize, optional
        Its observation statistics are stored; default: ``model.get_env()`` when that is one.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    elif path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz")
    if vecnormalize is None and getattr(model.get_env(), "norm_obs", False):
        vecnormalize = model.get_env()
    layers, activation = _actor_arrays(model)
    obs_size = layers[0][0].shape[1]
    expected = observation_layout(scenario.n_cells, scenario.n_values)
    if obs_size != list(expected.values())[-1].stop:
        raise ValueError(f"policy: the model takes {obs_size} inputs, the scenario's "
                         f"observations have {list(expected.values())[-1].stop}")
    arrays = {}
    for k, (w, b) in enumerate(layers[:-1]):
        arrays[f"hidden_{k}_weight"], arrays[f"hidden_{k}_bias"] = w, b
    arrays["action_weight"], arrays["action_bias"] = layers[-1]
    normalize = vecnormalize is not None and bool(getattr(vecnormalize, "norm_obs", False))
    if normalize:
        # a centralized critic's observations are [obs, state()]: the actor's statistics are
        # the first obs_size entries (baselines.central_critic)
        arrays["obs_mean"] = np.asarray(vecnormalize.obs_rms.mean, dtype=np.float64)[:obs_size]
        arrays["obs_var"] = np.asarray(vecnormalize.obs_rms.var, dtype=np.float64)[:obs_size]
    options = {k: v for k, v in (env_options or {}).items() if k in ENV_OPTIONS}
    meta = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "observation_size": int(obs_size),
        "observation_layout": _layout_json(scenario.n_cells, scenario.n_values),
        "n_hidden_layers": len(layers) - 1,
        "activation": activation,
        "normalize_observations": normalize,
        "clip_obs": float(vecnormalize.clip_obs) if normalize else None,
        "epsilon": float(vecnormalize.epsilon) if normalize else None,
        "scenario": scenario_to_dict(scenario),
        "env_options": options,
    }
    arrays["meta_json"] = np.array(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


# --------------------------------------------------------------------------- data-only policy
class DataOnlyPolicy(_SharedPolicy):
    """A policy read from a data-only file: a numpy forward pass of the deterministic action.

    Built by :func:`load_data_policy`. Bind it to an env with :meth:`check` (done by
    ``baselines.ppo.evaluate``), which refuses an env whose observations are laid out
    differently.

    Attributes
    ----------
    layers : list of ((n_out, n_in) float32, (n_out,) float32)
        The hidden layers, then ``action_net``.
    activation : str
        ``"tanh"`` or ``"relu"``, after every hidden layer.
    obs_mean, obs_var : (obs_size,) float64 or None
        Observation normalisation statistics.
    clip_obs, epsilon : float or None
    meta : dict
        The JSON record (layout, Scenario, env options).
    """

    def __init__(self, layers, activation: str, obs_mean, obs_var, clip_obs, epsilon, meta):
        self.layers = layers
        self.activation = activation
        self._act = _ACTIVATIONS[activation]
        self.obs_mean, self.obs_var = obs_mean, obs_var
        self.clip_obs, self.epsilon = clip_obs, epsilon
        self.meta = meta
        self.observation_size = int(meta["observation_size"])

    @property
    def scenario(self) -> Scenario:
        """The Scenario the policy was trained on."""
        return scenario_from_dict(self.meta["scenario"])

    @property
    def env_options(self) -> dict:
        """The env options it was trained with."""
        return dict(self.meta["env_options"])

    def check(self, env) -> DataOnlyPolicy:
        """Refuse (``ValueError``) an env whose observation layout or shape is not the policy's.

        Returns the policy itself, so ``policy.check(env)`` can be a policy factory's result.
        """
        sc = env.unwrapped.scenario
        want = _layout_json(sc.n_cells, sc.n_values)
        have = self.meta["observation_layout"]
        shape = tuple(env.unwrapped.observation_space(env.unwrapped.possible_agents[0]).shape)
        if have != want or shape != (self.observation_size,):
            diff = [f"{k}: policy {have.get(k)} vs env {want.get(k)}"
                    for k in dict.fromkeys([*have, *want]) if have.get(k) != want.get(k)]
            raise ValueError(
                f"policy: observation layout does not match the env (policy: "
                f"{self.observation_size} inputs, env: shape {shape}; "
                f"{'; '.join(diff) or 'same slices'})"
            )
        return self

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """``(n, obs_size)`` raw observations -> ``(n, 2) float32`` deterministic actions."""
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.observation_size:
            raise ValueError(f"observations: the policy takes (n, {self.observation_size}), "
                             f"got shape {x.shape}")
        if self.obs_mean is not None:
            # VecNormalize.normalize_obs, in float64, then float32 as the torch policy sees it
            x = _normalize(x, self.obs_mean, self.obs_var, self.epsilon, self.clip_obs)
        for w, b in self.layers[:-1]:
            x = self._act(x @ w.T + b)
        w, b = self.layers[-1]
        return np.clip(x @ w.T + b, -1.0, 1.0).astype(np.float32)



def _float_array(data, key: str, shape: tuple) -> np.ndarray:
    if key not in data:
        raise ValueError(f"policy: the file has no {key!r} array")
    a = data[key]
    if a.dtype.kind != "f" or a.shape != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"policy: {key!r} must be a finite float array of shape {shape}, "
                         f"got {a.dtype} {a.shape}")
    return a


def load_data_policy(path: str | Path) -> DataOnlyPolicy:
    """Read a data-only policy file: ``np.load(allow_pickle=False)`` and ``json``, nothing else.

    Parameters
    ----------
    path : str or Path
        A file written by :func:`export_policy` (``policy.npz``).

    Returns
    -------
    DataOnlyPolicy
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}  # an object array raises here, unread
    except (OSError, ValueError, EOFError) as err:
        raise ValueError(f"policy: {str(path)!r} is not a data-only policy file ({err})") from None
    if "meta_json" not in data:
        raise ValueError(f"policy: {str(path)!r} has no 'meta_json' record")
    try:
        meta = json.loads(str(data["meta_json"]))
    except ValueError as err:
        raise ValueError(f"policy: the 'meta_json' record is not JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"policy: {str(path)!r} is not an {FORMAT} file")
    if meta.get("version") != FORMAT_VERSION:
        raise ValueError(f"policy: format version {meta.get('version')!r} is not supported "
                         f"(this package reads version {FORMAT_VERSION})")
    if meta.get("activation") not in _ACTIVATIONS:
        raise ValueError(f"policy: unknown activation {meta.get('activation')!r}")
    size = meta.get("observation_size")
    layout = meta.get("observation_layout")
    slices_ok = isinstance(layout, dict) and layout and all(
        isinstance(v, list) and len(v) == 2 and all(isinstance(i, int) for i in v)
        for v in layout.values())
    if not isinstance(size, int) or not slices_ok or max(v[1] for v in layout.values()) != size:
        raise ValueError("policy: the observation layout and size do not agree")
    n_hidden = meta.get("n_hidden_layers")
    if not isinstance(n_hidden, int) or n_hidden < 0:
        raise ValueError(f"policy: n_hidden_layers must be an integer >= 0, got {n_hidden!r}")
    layers, n_in = [], size
    for k in range(n_hidden):
        n_out = data[f"hidden_{k}_bias"].shape[0] if f"hidden_{k}_bias" in data else -1
        w = _float_array(data, f"hidden_{k}_weight", (n_out, n_in))
        layers.append((w.astype(np.float32),
                       _float_array(data, f"hidden_{k}_bias", (n_out,)).astype(np.float32)))
        n_in = n_out
    w = _float_array(data, "action_weight", (2, n_in))
    layers.append((w.astype(np.float32),
                   _float_array(data, "action_bias", (2,)).astype(np.float32)))
    mean = var = clip = eps = None
    if meta.get("normalize_observations"):
        mean = _float_array(data, "obs_mean", (size,)).astype(np.float64)
        var = _float_array(data, "obs_var", (size,)).astype(np.float64)
        clip, eps = float(meta["clip_obs"]), float(meta["epsilon"])
        if np.any(var < 0) or not clip > 0 or not eps >= 0:
            raise ValueError("policy: normalisation statistics out of range")
    return DataOnlyPolicy(layers, meta["activation"], mean, var, clip, eps, meta)
