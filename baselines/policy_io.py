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
    record of the architecture, the observation layout (names and slices), the Scenario it was
    trained on (every field; the partition as its polygons) and the env options.
    :func:`load_data_policy` reads it with ``np.load(allow_pickle=False)`` and ``json`` only,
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

import dataclasses
import json
import re
import zipfile
import zlib
from pathlib import Path

import numpy as np

from infogather_env.env import observation_layout
from infogather_env.scenarios import Scenario
from infogather_env.world import Partition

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


def _env_observations(env) -> tuple[Scenario, tuple, np.ndarray, np.ndarray]:
    """An env's Scenario, one agent's observation shape and its ``(obs_size,)`` bounds.

    ``env`` is a PettingZoo env (``observation_space(agent)``) or the vector env
    (``single_observation_space``).
    """
    base = getattr(env, "unwrapped", env)
    space = getattr(base, "single_observation_space", None)
    if space is None:
        space = base.observation_space(base.possible_agents[0])
    return base.scenario, tuple(space.shape), np.asarray(space.low), np.asarray(space.high)


def _unit_bounded(low: np.ndarray, high: np.ndarray, region: slice) -> np.ndarray:
    """``(region size,) bool``: the entries of ``region`` whose bounds are exactly ``[0, 1]``."""
    return (low[region] == 0) & (high[region] == 1)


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
        "hidden_sizes": [int(w.shape[0]) for w, _ in layers[:-1]],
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

    Built by :func:`load_data_policy`. Bind it to an env with :meth:`check` (as every policy
    factory does: ``baselines.ppo.evaluate``, the command line), which refuses an env whose
    observations are laid out differently.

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
        sc, shape, _, _ = _env_observations(env)
        want = _layout_json(sc.n_cells, sc.n_values)
        have = self.meta["observation_layout"]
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


def _refuse(path: Path, field: str, message: str) -> ValueError:
    """The error of a malformed policy file: it names the file and the field."""
    return ValueError(f"policy: {str(path)!r}, {field}: {message}")


def _float_array(path: Path, data: dict, key: str, shape: tuple) -> np.ndarray:
    a = data[key]
    if a.dtype.kind != "f" or a.shape != shape or not np.all(np.isfinite(a)):
        raise _refuse(path, key, f"must be a finite float array of shape {shape}, got "
                      f"{a.dtype} {a.shape}")
    return a


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of the ``.npz``, read with ``allow_pickle=False`` (an object array raises)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f"policy: {str(path)!r} is not a data-only policy file "
                         f"({type(err).__name__}: {err})") from None


def _read_meta(path: Path, data: dict) -> dict:
    """The ``meta_json`` record, its fields checked for type (their agreement comes later)."""
    if "meta_json" not in data or data["meta_json"].dtype.kind != "U" or data["meta_json"].ndim:
        raise _refuse(path, "meta_json", "the file has no JSON record (a 0-d string array)")
    try:
        meta = json.loads(str(data["meta_json"]))
    except ValueError as err:
        raise _refuse(path, "meta_json", f"not JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _refuse(path, "format", f"not an {FORMAT} file")
    if meta.get("version") != FORMAT_VERSION:
        raise _refuse(path, "version", f"{meta.get('version')!r} is not supported (this "
                      f"package reads version {FORMAT_VERSION})")
    if meta.get("activation") not in _ACTIVATIONS:
        raise _refuse(path, "activation", f"must be one of {sorted(_ACTIVATIONS)}, got "
                      f"{meta.get('activation')!r}")
    size, layout = meta.get("observation_size"), meta.get("observation_layout")
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise _refuse(path, "observation_size", f"must be an integer >= 1, got {size!r}")
    slices_ok = isinstance(layout, dict) and layout and all(
        isinstance(v, list) and len(v) == 2 and all(type(i) is int for i in v)
        for v in layout.values())
    if not slices_ok or max(v[1] for v in layout.values()) != size:
        raise _refuse(path, "observation_layout", f"must be {{name: [start, stop]}} ending at "
                      f"observation_size {size}, got {layout!r}")
    for key in ("scenario", "env_options"):
        if not isinstance(meta.get(key), dict):
            raise _refuse(path, key, f"must be a JSON object, got {meta.get(key)!r}")
    try:
        scenario_from_dict(meta["scenario"])
    except (ValueError, TypeError) as err:
        raise _refuse(path, "scenario", str(err).removeprefix("policy: ")) from None
    return meta


def _read_layers(path: Path, data: dict, meta: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """The actor's layers as the arrays hold them; the record must agree (count and widths)."""
    found = sorted(int(m.group(1)) for k in data
                   if (m := re.fullmatch(r"hidden_(\d+)_weight", k)))
    if found != list(range(len(found))):
        raise _refuse(path, "hidden_k_weight", f"hidden layers must be numbered 0, 1, ...; the "
                      f"file holds {found}")
    n_hidden = meta.get("n_hidden_layers")
    if n_hidden != len(found) or isinstance(n_hidden, bool):
        raise _refuse(path, "n_hidden_layers", f"the record says {n_hidden!r}, the arrays hold "
                      f"{len(found)} hidden layers")
    names = [(f"hidden_{k}_weight", f"hidden_{k}_bias") for k in found]
    names.append(("action_weight", "action_bias"))
    missing = [key for pair in names for key in pair if key not in data]
    if missing:
        raise _refuse(path, missing[0], "the array is missing")
    layers, n_in = [], meta["observation_size"]
    for k, (w_key, b_key) in enumerate(names):
        # a hidden layer's width is its weight's row count; action_net has 2 outputs
        n_out = 2 if k == len(found) else (data[w_key].shape[0] if data[w_key].ndim else 0)
        if n_out < 1:
            raise _refuse(path, w_key, f"a layer needs at least one output, got shape "
                          f"{data[w_key].shape}")
        w = _float_array(path, data, w_key, (n_out, n_in))
        layers.append((w.astype(np.float32),
                       _float_array(path, data, b_key, (n_out,)).astype(np.float32)))
        n_in = n_out
    widths = [w.shape[0] for w, _ in layers[:-1]]
    # files of the first writers of version 1 carry no hidden_sizes: the arrays decide alone
    if meta.get("hidden_sizes", widths) != widths:
        raise _refuse(path, "hidden_sizes", f"the record says {meta.get('hidden_sizes')!r}, "
                      f"the arrays have widths {widths}")
    return layers


def _read_normalisation(path: Path, data: dict, meta: dict):
    """``(mean, var, clip_obs, epsilon)``, all None without normalisation; checked to agree."""
    normalize = meta.get("normalize_observations")
    if not isinstance(normalize, bool):
        raise _refuse(path, "normalize_observations", f"must be true or false, got {normalize!r}")
    if not normalize:
        extra = [k for k in ("obs_mean", "obs_var") if k in data]
        extra += [k for k in ("clip_obs", "epsilon") if meta.get(k) is not None]
        if extra:
            raise _refuse(path, extra[0], "given, but the record says normalize_observations "
                          "is false")
        return None, None, None, None
    for key in ("obs_mean", "obs_var"):
        if key not in data:
            raise _refuse(path, key, "the array is missing (normalize_observations is true)")
    size = meta["observation_size"]
    mean = _float_array(path, data, "obs_mean", (size,)).astype(np.float64)
    var = _float_array(path, data, "obs_var", (size,)).astype(np.float64)
    if np.any(var < 0):
        raise _refuse(path, "obs_var", "a variance is negative")
    for key in ("clip_obs", "epsilon"):
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
            raise _refuse(path, key, f"must be a finite number > 0, got {v!r}")
    return mean, var, float(meta["clip_obs"]), float(meta["epsilon"])


def load_data_policy(path: str | Path) -> DataOnlyPolicy:
    """Read a data-only policy file: ``np.load(allow_pickle=False)`` and ``json``, nothing else.

    The architecture comes from the arrays (``hidden_k_weight`` / ``_bias`` for k = 0, 1, ...,
    ``action_weight``, ``action_bias``, and ``obs_mean`` / ``obs_var``); the JSON record must
    agree with them, and nothing else may be in the file.

    Parameters
    ----------
    path : str or Path
        A file written by :func:`export_policy` (``policy.npz``).

    Returns
    -------
    DataOnlyPolicy

    Raises
    ------
    ValueError
        Naming the file and the field: not a readable ``.npz`` (truncated, an object array),
        a malformed record, or a record that disagrees with the arrays.
    """
    path = Path(path)
    data = _read_arrays(path)
    meta = _read_meta(path, data)
    layers = _read_layers(path, data, meta)
    mean, var, clip, eps = _read_normalisation(path, data, meta)
    known = {"meta_json", "action_weight", "action_bias", "obs_mean", "obs_var"}
    known |= {f"hidden_{k}_{p}" for k in range(len(layers) - 1) for p in ("weight", "bias")}
    unknown = sorted(set(data) - known)
    if unknown:
        raise _refuse(path, unknown[0], f"unexpected arrays {unknown}")
    return DataOnlyPolicy(layers, meta["activation"], mean, var, clip, eps, meta)
