"""Hyper-parameter files in the RL Baselines3 Zoo format: ``agents/hyperparams/{algo}.yml``, one
entry per Gymnasium id (``driveline_env/TipIn-v0: {n_envs: 32, policy: MlpPolicy, n_timesteps:
!!float 2e6, ...}``), read here by ``python -m driveline_agents.train`` and usable as they are by
``python -m rl_zoo3.train --algo ppo --env driveline_env/TipIn-v0 --gym-packages driveline_env
--conf-file agents/hyperparams/ppo.yml``.

The Zoo's own keys that an entry may hold besides the algorithm's constructor arguments:
``n_envs``, ``n_timesteps``, ``policy``, ``normalize`` (a bool or a dict string such as
``"{'norm_obs': True, 'norm_reward': False}"``), ``policy_kwargs`` (a ``dict(...)`` string),
``env_wrapper`` (``driveline_agents.wrappers.ResidualAction`` with its ``scale``: the agent's
action is a correction of the driver's demand), ``noise_type``/``noise_std`` (the off-policy
algorithms' action noise) and the ``lin_`` prefix of a linearly decaying learning rate or clip
range. Anything else in the Zoo's vocabulary (``frame_stack``, ``vec_env_wrapper``, ``callback``)
is refused with its name rather than ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The committed files (one per algorithm).
HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"
#: The Gymnasium namespace of the tasks.
NAMESPACE = "driveline_env/"
#: The residual wrapper's name in ``env_wrapper`` (the Zoo imports it by this path).
RESIDUAL = "driveline_agents.wrappers.ResidualAction"
_ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "env_wrapper", "noise_type", "noise_std"}
_REFUSED = {"frame_stack", "vec_env_wrapper", "callback", "normalize_kwargs", "env_kwargs"}


@dataclass(frozen=True)
class Entry:
    """One (algorithm, task) entry, split into what the trainer sets up and the algorithm's own
    constructor arguments (``hp``, with ``policy_kwargs`` as a dict)."""

    algo: str
    env_id: str
    n_envs: int
    n_timesteps: int
    policy: str
    normalize: dict[str, bool]
    residual: float
    hp: dict[str, Any] = field(default_factory=dict)
    #: The entry as written in the file (for the card).
    raw: dict[str, Any] = field(default_factory=dict)


def path_for(algo: str, directory: Path | None = None) -> Path:
    return Path(directory or HYPERPARAMS_DIR) / f"{algo}.yml"


def shown_path(algo: str, directory: Path | None = None) -> str:
    """Where ``algo``'s file is, as a card records it: relative to the repository if inside."""
    path = path_for(algo, directory).resolve()
    try:
        return str(path.relative_to(HYPERPARAMS_DIR.parent.parent))
    except ValueError:
        return str(path)


def env_id(task: str) -> str:
    return task if task.startswith(NAMESPACE) else NAMESPACE + task


def read(path: Path) -> dict[str, dict[str, Any]]:
    """The entries of one file, keyed by Gymnasium id (``ValueError`` if it is not a mapping of
    mappings)."""
    import yaml

    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ValueError(f"{path}: expected a mapping of Gymnasium ids to mappings")
    return data


def _eval_kwargs(text: str, where: str) -> dict[str, Any]:
    # The Zoo evaluates these strings; a namespace of dict and torch.nn (activation functions) only.
    import torch.nn as nn

    try:
        value = eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn, "True": True, "False": False})  # noqa: S307
    except Exception as e:
        raise ValueError(f"{where}: cannot read {text!r}: {e}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{where}: expected a dict, got {text!r}")
    return value


def _schedule(value: Any) -> Any:
    """The Zoo's ``lin_X``: X decaying linearly to 0 over training, and 0 after it. SB3's progress
    goes below 0 when the last rollout ends past ``n_timesteps`` (1 007 616 steps of 8192-step
    rollouts for 1 M): the Zoo's plain ``progress * X`` then makes the last update's learning rate
    negative, a step uphill that cost the committed agents up to half their reward."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: max(progress_remaining, 0.0) * start
    return value


def entry(algo: str, task: str, directory: Path | None = None) -> Entry:
    """The entry of ``task`` (a Gymnasium id, with or without ``driveline_env/``) in ``algo``'s
    file; ``KeyError`` naming the ids the file has if it has none for ``task``."""
    path = path_for(algo, directory)
    if not path.exists():
        raise FileNotFoundError(f"no hyper-parameter file {path}")
    entries = read(path)
    gid = env_id(task)
    if gid not in entries:
        raise KeyError(f"{path.name} has no entry {gid!r}; it has {', '.join(entries)}")
    return parse(algo, gid, entries[gid], f"{path.name}:{gid}")


def parse(algo: str, gid: str, raw: dict[str, Any], where: str = "entry") -> Entry:
    refused = sorted(set(raw) & _REFUSED)
    if refused:
        raise ValueError(f"{where}: {refused} are not supported by driveline_agents.train")
    hp = {k: _schedule(v) for k, v in raw.items() if k not in _ZOO_KEYS}
    if isinstance(hp.get("policy_kwargs"), str):
        hp["policy_kwargs"] = _eval_kwargs(hp["policy_kwargs"], f"{where} policy_kwargs")
    norm = raw.get("normalize", False)
    if isinstance(norm, str):
        norm = _eval_kwargs(norm, f"{where} normalize")
    normalize = (
        {"norm_obs": bool(norm), "norm_reward": bool(norm)}
        if isinstance(norm, bool)
        else {"norm_obs": bool(norm.get("norm_obs", True)), "norm_reward": bool(norm.get("norm_reward", True))}
    )
    residual = 0.0
    wrappers = raw.get("env_wrapper")
    if wrappers is not None:
        items = wrappers if isinstance(wrappers, list) else [wrappers]
        for w in items:
            name, kwargs = (w, {}) if isinstance(w, str) else next(iter(w.items()))
            if name != RESIDUAL:
                raise ValueError(f"{where}: env_wrapper {name!r} is not supported (only {RESIDUAL})")
            residual = float((kwargs or {}).get("scale", 0.0))
    if "noise_type" in raw:
        if raw["noise_type"] != "normal":
            raise ValueError(f"{where}: noise_type {raw['noise_type']!r} (only 'normal')")
        hp["action_noise"] = float(raw.get("noise_std", 0.1))
    return Entry(
        algo=algo,
        env_id=gid,
        n_envs=int(raw.get("n_envs", 1)),
        n_timesteps=int(float(raw.get("n_timesteps", 1e6))),
        policy=str(raw.get("policy", "MlpPolicy")),
        normalize=normalize,
        residual=residual,
        hp=hp,
        raw=dict(raw),
    )
