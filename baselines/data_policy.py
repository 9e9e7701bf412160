"""The data-only policy file ``policy.npz``: export, the numpy forward pass, and its reader.

See :mod:`baselines.policy_io` for the two formats and the one loader. A file holds the actor
MLP's weights and biases, the observation normalisation statistics and a JSON record: the
architecture, the observation layout, and the environment it was trained on as
``EnvSpec(...).to_dict()`` serialises it (``scenario``: every Scenario field in
:mod:`infogather_env.serialize`'s canonical form; ``env_options``: every option of
``infogather_env.spec.ENV_OPTIONS``). Files written before that form (plain lists, non-finite
floats as JSON's ``Infinity``, only the options given) load the same.
"""

from __future__ import annotations

import json
import re
import zipfile
import zlib
from pathlib import Path

import numpy as np

from infogather_env.env import observation_layout
from infogather_env.scenarios import Scenario
from infogather_env.serialize import scenario_from_dict
from infogather_env.spec import ENV_OPTIONS, EnvSpec

__all__ = ["DataOnlyPolicy", "export_policy", "load_data_policy", "POLICY_FILE"]

POLICY_FILE = "policy.npz"
FORMAT = "infogather-policy"
FORMAT_VERSION = 1
_ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}


# --------------------------------------------------------------------------- shared pieces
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
        The env options it was trained with (``infogather_env.spec.ENV_OPTIONS``: ``max_cycles``,
        ``reward``, ``team_reward``, ``centralized_reference``, ``failures``); the file records
        all of them as ``EnvSpec(scenario, **env_options).to_dict()`` does.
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
    # the EnvSpec's serialisation: every env option, checked with the Scenario
    env_options = {k: v for k, v in (env_options or {}).items() if k in ENV_OPTIONS}
    record = EnvSpec(scenario, **env_options).to_dict()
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
        "scenario": record["scenario"],
        "env_options": {k: record[k] for k in ENV_OPTIONS},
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
        return scenario_from_dict(self.meta["scenario"], "policy: the recorded scenario")

    @property
    def env_options(self) -> dict:
        """The env options it was trained with (older files record only the options given)."""
        return dict(self.meta["env_options"])

    @property
    def spec(self) -> EnvSpec:
        """The one-world ``EnvSpec`` it was trained on (options a file does not record: defaults)."""
        return EnvSpec.from_dict({"scenario": self.meta["scenario"], **self.env_options})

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
        scenario_from_dict(meta["scenario"], "policy: the recorded scenario")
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
