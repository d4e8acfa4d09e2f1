"""Train stable-baselines3 agents (PPO, SAC, TD3) on the driveline tasks.

``python -m driveline_agents.train --task TipIn-v0 --algo ppo --timesteps 400000`` trains on
``driveline_env.sb3.DrivelineVecEnv`` (in-process, or ``--backend grpc://HOST:PORT``), with
observation and reward normalisation (``VecNormalize``), evaluation on held-out seeds, optional
TensorBoard logs and checkpoints, and writes under ``agents/models/NAME/``: ``model.zip``,
``vecnormalize.pkl`` and ``card.json`` (task, options, algorithm, hyper-parameters, seeds,
timesteps, wall time, final evaluation). ``load_agent(path, env)`` runs a saved agent behind the
controllers' interface (``act(obs) -> actions``). Several ``--algo``/``--seed`` values,
``--compensator both`` or ``--grid KEY=V1,V2`` make a sweep (``driveline_agents.sweep``), with
``--ray [ADDRESS]`` as Ray Tune trials.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from driveline_agents import cli, zoo
from driveline_agents.wrappers import residual_env, residual_torque

__all__ = ["ALGOS", "SB3Policy", "load_agent", "residual_env", "residual_torque", "train"]

ALGOS = ("ppo", "sac", "td3", "tqc", "crossq", "recurrentppo")
#: The off-policy learners (replay buffer, ``action_noise``) and the recurrent ones (LSTM state).
OFF_POLICY = frozenset({"sac", "td3", "tqc", "crossq"})
RECURRENT = frozenset({"recurrentppo"})
#: Held-out evaluation seeds start here (training instances use seed, seed + 1, ...).
EVAL_SEED = 1_000_000
#: The learning curve's held-out episodes start here (apart from the final evaluation's).
CURVE_SEED = 2_000_000
#: Episodes per learning-curve point.
CURVE_EPISODES = 16
#: The plateau criterion: the evaluation reward over the last fifth of the steps improves by less
#: than this fraction of its value at the start of that fifth.
PLATEAU_TOL = 0.02


def algo_class(algo: str) -> Any:
    """The SB3 (or sb3-contrib) class of ``algo``."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    if algo in ("ppo", "sac", "td3"):
        import stable_baselines3 as sb3

        return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]
    try:
        import sb3_contrib
    except ImportError:  # pragma: no cover - depends on the installed extras
        raise SystemExit(f"{algo} needs sb3-contrib: pip install 'driveline_agents[train]'") from None
    return {"tqc": sb3_contrib.TQC, "crossq": sb3_contrib.CrossQ, "recurrentppo": sb3_contrib.RecurrentPPO}[algo]


#: The constructor arguments ``make_model`` sets itself, not hyper-parameters.
_FIXED = {"self", "policy", "env", "seed", "verbose", "tensorboard_log", "device", "_init_setup_model"}


def accepted_hp(algo: str) -> set[str]:
    """The hyper-parameters ``algo`` takes (``action_noise``: the off-policy learners' Gaussian
    exploration noise, as its standard deviation; see ``make_model``)."""
    import inspect

    known = set(inspect.signature(algo_class(algo).__init__).parameters) - _FIXED
    return known | {"action_noise"} if algo in OFF_POLICY else known - {"action_noise"}


def check_hp(algo: str, hp: dict[str, Any]) -> None:
    """``ValueError`` naming the hyper-parameters ``algo``'s class does not take (checked before
    any environment is made; SB3 would raise a ``TypeError`` after)."""
    unknown = sorted(set(hp) - accepted_hp(algo))
    if unknown:
        raise ValueError(f"unknown {algo} hyper-parameter(s) {unknown}; known: {', '.join(sorted(accepted_hp(algo)))}")


def make_model(
    algo: str, env: Any, seed: int, hp: dict[str, Any], tensorboard: str | None = None, policy: str = "MlpPolicy"
) -> Any:
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = dict(hp)
    if "action_noise" in kwargs:
        std = float(kwargs.pop("action_noise"))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(1), std * np.ones(1))
    try:
        return algo_class(algo)(policy, env, seed=seed, verbose=0, tensorboard_log=tensorboard, device="cpu", **kwargs)
    except (AssertionError, TypeError, ValueError) as e:
        # SB3 checks hyper-parameter values with asserts (a learning rate that is a string).
        raise ValueError(f"{algo} hyper-parameters {hp}: {e}") from None


class SB3Policy:
    """A saved agent behind the controllers' interface: ``reset(obs, mask)``, ``act(obs)``. A
    recurrent policy keeps its LSTM state per instance, cleared where ``reset`` says."""

    def __init__(
        self, model: Any, obs_rms: Any, clip_obs: float, eps: float, name: str, residual: float = 0.0,
        spec: dict[str, Any] | None = None, recurrent: bool = False,
    ) -> None:  # fmt: skip
        self.model, self.obs_rms, self.clip_obs, self.eps, self.name = model, obs_rms, clip_obs, eps, name
        self.residual, self.spec, self.recurrent = residual, spec, recurrent
        self._state: Any = None
        self._starts: np.ndarray | None = None

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        n = len(obs)
        if self._starts is None or len(self._starts) != n or mask is None:
            self._state, self._starts = None, np.ones(n, dtype=bool)
        else:
            self._starts = self._starts | np.asarray(mask, dtype=bool)

    def act(self, obs: np.ndarray) -> np.ndarray:
        raw = np.asarray(obs, dtype=np.float64)
        x = raw
        if self.obs_rms is not None:
            x = np.clip((x - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.eps), -self.clip_obs, self.clip_obs)
        if self.recurrent:
            starts = self._starts if self._starts is not None and len(self._starts) == len(x) else np.ones(len(x), bool)
            a, self._state = self.model.predict(
                x.astype(np.float32), state=self._state, episode_start=starts, deterministic=True
            )
            self._starts = np.zeros(len(x), dtype=bool)
        else:
            a, _ = self.model.predict(x.astype(np.float32), deterministic=True)
        a = np.asarray(a, dtype=np.float32).reshape(len(x), -1)
        if self.residual:
            if self.spec is None:
                raise ValueError("a residual agent needs the task's spec")
            return residual_torque(raw, a, self.spec, self.residual)
        return a


def load_agent(path: Path | str, seed: int | None = None) -> SB3Policy:
    """The agent saved in ``path`` (a directory with ``model.zip``, ``vecnormalize.pkl``,
    ``card.json``); ``seed``: one of the other training seeds kept in ``path/seeds/s{seed}``."""
    import pickle

    path = Path(path)
    card = json.loads((path / "card.json").read_text())
    where = path if seed is None or seed == card["seed"] else path / "seeds" / f"s{seed}"
    if not (where / "model.zip").exists():
        raise FileNotFoundError(f"{path}: no model for training seed {seed}")
    model = algo_class(card["algo"]).load(where / "model.zip", device="cpu")
    obs_rms, clip, eps = None, 10.0, 1e-8
    norm = where / "vecnormalize.pkl"
    if norm.exists():
        with norm.open("rb") as f:
            vn = pickle.load(f)
        obs_rms, clip, eps = vn.obs_rms, vn.clip_obs, vn.epsilon
    residual = float(card.get("residual", 0.0))
    spec = None
    if residual:
        from driveline_env import task_spec_dict

        spec = task_spec_dict(card["task"], card.get("options", {}))
    name = card.get("name", path.name) + ("" if where is path else f" (seed {seed})")
    return SB3Policy(model, obs_rms, clip, eps, name, residual, spec, recurrent=card["algo"] in RECURRENT)


def plateau(curve: dict[str, list[float]], tol: float = PLATEAU_TOL) -> dict[str, Any]:
    """Whether a learning curve has levelled off: the mean evaluation reward over the last 20 % of
    the steps against the mean over the 20 % before, as a fraction of the latter's magnitude
    (rewards are penalties: higher is better; means, because single points are noisy)."""
    steps, reward = np.asarray(curve["timesteps"], float), np.asarray(curve["reward"], float)
    if len(steps) < 2:
        return {"improvement_last_20pct": None, "plateau": False, "tolerance": tol}
    end = steps[-1]
    last = reward[steps > 0.8 * end]
    before = reward[(steps > 0.6 * end) & (steps <= 0.8 * end)]
    if len(before) == 0:
        last, before = reward[-1:], reward[-2:-1]
    gain = float((last.mean() - before.mean()) / max(abs(before.mean()), 1e-12))
    return {"improvement_last_20pct": round(gain, 4), "plateau": bool(gain < tol), "tolerance": tol}


def _curve_callback(
    curve: dict[str, list[float]], every: int, policy_of: Callable[[], SB3Policy], evaluate: Any
) -> Any:
    """Evaluates the current policy every ``every`` env steps on the curve's held-out episodes and
    appends (timesteps, training wall time without the evaluations, mean episode reward)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Curve(BaseCallback):
        def _on_training_start(self) -> None:
            self.start, self.spent, self.next = time.time(), 0.0, every

        def _point(self) -> None:
            t0 = time.time()
            curve["timesteps"].append(int(self.num_timesteps))
            curve["wall_seconds"].append(round(t0 - self.start - self.spent, 2))
            curve["reward"].append(float(evaluate(policy_of()).reward))
            self.spent += time.time() - t0

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                self._point()
                self.next += every * (1 + (self.num_timesteps - self.next) // every)
            return True

        def _on_training_end(self) -> None:
            # The last point is the trained policy's.
            if not curve["timesteps"] or curve["timesteps"][-1] < self.num_timesteps:
                self._point()

    return Curve()


def _parse_hp(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--hp expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _progress_callback(report: Callable[[dict[str, float]], None], every: int) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            self.total, self.count, self.last = 0.0, 0, 0

        def _on_step(self) -> bool:
            r = self.training_env.get_original_reward()  # VecNormalize: the task's own reward
            self.total, self.count = self.total + float(np.sum(r)), self.count + len(r)
            if self.num_timesteps - self.last >= every:
                report({"timesteps": float(self.num_timesteps), "reward_per_step": self.total / self.count})
                self.total, self.count, self.last = 0.0, 0, self.num_timesteps
            return True

    return Progress()


def train(
    task: str,
    algo: str,
    timesteps: int | None = None,
    seed: int = 0,
    n_envs: int | None = None,
    compensator: bool = False,
    backend: str | None = None,
    out: Path | None = None,
    name: str | None = None,
    hp: dict[str, Any] | None = None,
    eval_episodes: int = 32,
    eval_freq: int = 0,
    checkpoint_freq: int = 0,
    tensorboard: str | None = None,
    progress: bool = False,
    options: dict[str, Any] | None = None,
    torch_threads: int = 1,
    residual: float | None = None,
    threads: int | None = None,
    report: Callable[[dict[str, float]], None] | None = None,
    report_freq: int = 0,
    hyperparams: Path | None = None,
    curve_points: int = 0,
    scale: float = 1.0,
    curve_episodes: int = CURVE_EPISODES,
) -> dict[str, Any]:
    """Trains one agent and (with ``out``) saves it; returns its card. The hyper-parameters are
    ``algo``'s entry for ``task`` in ``hyperparams/{algo}.yml`` (default ``agents/hyperparams``,
    the RL Zoo format: see ``driveline_agents.zoo``) with ``hp`` over them; ``timesteps``,
    ``n_envs`` and ``residual`` default to the entry's (its ``n_timesteps`` times ``scale``).
    Torch runs on ``torch_threads`` threads (small MLPs gain nothing from more, and the
    environment engine wants the cores); the engine on ``threads`` (default: all cores; results
    do not depend on it). ``residual`` > 0: actions are corrections of up to that many N·m on
    the driver's demand (``driveline_agents.wrappers``). ``curve_points`` > 0: the learning
    curve, that many evaluations of the current policy on ``curve_episodes`` held-out episodes
    during training, goes into the card with its plateau test. ``report`` (with ``report_freq`` > 0) is called
    every ``report_freq`` env steps with the timesteps so far and the mean reward per env step
    since the last call (how a Ray Tune trial reports progress to its scheduler)."""
    import torch

    entry = zoo.entry(algo, task, hyperparams)
    hp = dict(hp or {})
    check_hp(algo, hp)
    params = {**entry.hp, **hp}
    check_hp(algo, params)
    timesteps = int(timesteps if timesteps is not None else max(1, round(entry.n_timesteps * scale)))
    n_envs = int(n_envs if n_envs is not None else entry.n_envs)
    residual = float(residual if residual is not None else entry.residual)
    if tensorboard is not None:
        try:
            import tensorboard as _tb  # noqa: F401
        except ImportError:
            raise SystemExit(
                "--tensorboard needs the tensorboard package: pip install 'driveline_agents[tensorboard]'"
            ) from None
    torch.set_num_threads(torch_threads)
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from driveline_agents.evaluate import evaluate
    from driveline_env.sb3 import DrivelineVecEnv

    opts = {**(options or {}), "compensator": compensator}

    def make_env(n: int, s: int) -> Any:
        base = DrivelineVecEnv(task, n_envs=n, seed=s, threads=threads, backend=backend, info_fields=(), **opts)
        return residual_env(base, residual) if residual else base

    gamma = float(params.get("gamma", 0.99))
    env = VecNormalize(make_env(n_envs, seed), gamma=gamma, **entry.normalize)
    model = make_model(algo, env, seed, params, tensorboard, entry.policy)
    name = name or f"{algo}_{task.split('-')[0].lower()}{'_comp' if compensator else ''}_s{seed}"
    target = None if out is None else Path(out) / name
    recurrent = algo in RECURRENT
    base_env = env.venv.venv if residual else env.venv

    def current_policy() -> SB3Policy:
        import copy

        rms = copy.deepcopy(env.obs_rms) if entry.normalize["norm_obs"] else None
        return SB3Policy(model, rms, env.clip_obs, env.epsilon, name, residual, base_env.spec_dict, recurrent)

    callbacks = []
    eval_env = None
    if eval_freq > 0:
        eval_env = VecNormalize(make_env(min(eval_episodes, 16), EVAL_SEED), training=False, norm_reward=False)
        callbacks.append(
            EvalCallback(
                eval_env,
                n_eval_episodes=eval_episodes,
                eval_freq=max(1, eval_freq // n_envs),
                best_model_save_path=None if target is None else str(target / "best"),
                deterministic=True,
                verbose=0,
            )
        )
    curve: dict[str, list[float]] = {"timesteps": [], "wall_seconds": [], "reward": []}
    if curve_points > 0:
        every = max(n_envs, timesteps // curve_points)
        scorer = lambda pol: evaluate(  # noqa: E731
            lambda v: pol, task, curve_episodes, seed=CURVE_SEED, backend=backend, threads=threads, **opts
        )
        callbacks.append(_curve_callback(curve, every, current_policy, scorer))
    if report is not None and report_freq > 0:
        callbacks.append(_progress_callback(report, report_freq))
    if checkpoint_freq > 0 and target is not None:
        every = max(1, checkpoint_freq // n_envs)
        callbacks.append(CheckpointCallback(every, str(target / "checkpoints"), name_prefix=algo))
    start = time.time()
    model.learn(timesteps, callback=CallbackList(callbacks) if callbacks else None, progress_bar=progress)
    wall = time.time() - start
    card: dict[str, Any] = {
        "name": name,
        "task": task,
        "algo": algo,
        "options": opts,
        "hyperparams_file": zoo.shown_path(algo, hyperparams),
        "hyperparams_entry": entry.env_id,
        "hyperparameters": {**entry.raw, **hp},
        "policy": entry.policy,
        "action": f"residual: the driver's demand ± {residual:g} N·m" if residual else "torque: the command itself",
        "seed": seed,
        "n_envs": n_envs,
        "timesteps": int(model.num_timesteps),
        "wall_seconds": round(wall, 1),
        "machine": f"{platform.machine()}, {platform.system()}",
        "normalize": {"obs": entry.normalize["norm_obs"], "reward": entry.normalize["norm_reward"], "gamma": gamma},
        "torch_threads": torch_threads,
        "residual": residual,
    }
    if curve_points > 0:
        card["learning_curve"] = {"episodes": curve_episodes, "seed": CURVE_SEED, **curve}
        card["plateau"] = plateau(curve)
    if target is not None:
        target.mkdir(parents=True, exist_ok=True)
        model.save(target / "model.zip")
        env.save(str(target / "vecnormalize.pkl"))
        (target / "card.json").write_text(json.dumps(card, indent=2) + "\n")
        policy = load_agent(target)
    else:
        policy = current_policy()
    score = evaluate(lambda v: policy, task, eval_episodes, seed=EVAL_SEED, backend=backend, **opts)
    card["evaluation"] = {"episodes": eval_episodes, "seed": EVAL_SEED, **score.as_dict()}
    if target is not None:
        (target / "card.json").write_text(json.dumps(card, indent=2) + "\n")
    env.close()
    if eval_env is not None:
        eval_env.close()
    return card


def train_scale(value: float | None = None) -> float:
    """``value``, else ``$TRAIN_SCALE``, else 1: the fraction of each entry's ``n_timesteps``
    trained (a smoke run of ``make train`` sets it small)."""
    import os

    if value is not None:
        return value
    raw = os.environ.get("TRAIN_SCALE", "1")
    try:
        out = float(raw)
    except ValueError:
        raise SystemExit(f"TRAIN_SCALE must be a number, got {raw!r}") from None
    if not (np.isfinite(out) and out > 0):
        raise SystemExit(f"TRAIN_SCALE must be positive, got {raw!r}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--algo", nargs="+", default=["ppo"], choices=ALGOS, help="several: a sweep over them")
    ap.add_argument(
        "--timesteps", type=cli.count(1), default=None,
        help="default: the hyper-parameter entry's n_timesteps times --scale",
    )  # fmt: skip
    ap.add_argument(
        "--scale", type=cli.finite(0.0), default=None,
        help="fraction of the entry's n_timesteps to train (default: $TRAIN_SCALE, else 1)",
    )  # fmt: skip
    ap.add_argument(
        "--hyperparams", type=Path, default=None, metavar="DIR",
        help="the RL-Zoo-format files {algo}.yml (default: agents/hyperparams)",
    )  # fmt: skip
    ap.add_argument(
        "--curve-points", type=cli.count(0), default=20,
        help="learning-curve evaluations on held-out episodes during training (0: none)",
    )  # fmt: skip
    ap.add_argument(
        "--curve-episodes", type=cli.count(1), default=CURVE_EPISODES, help="held-out episodes per curve point"
    )
    ap.add_argument("--seed", nargs="+", type=cli.count(0), default=[0], help="several: a sweep over them")
    ap.add_argument("--n-envs", type=cli.count(1), default=None, help="default: the entry's n_envs")
    ap.add_argument(
        "--compensator", nargs="?", const="on", default="off", choices=("off", "on", "both"),
        help="train with the compensator (on); both: a sweep over off and on",
    )  # fmt: skip
    ap.add_argument("--backend", default=None, help="grpc://HOST:PORT (default: in-process)")
    ap.add_argument("--out", type=Path, default=None, help="default: agents/models, for a sweep results/sweep")
    ap.add_argument("--name", default=None)
    ap.add_argument("--hp", action="append", default=[], metavar="KEY=VALUE", help="hyper-parameter override")
    ap.add_argument(
        "--grid", action="append", default=[], metavar="KEY=V1,V2",
        help="sweep a hyper-parameter over these values (repeatable: the grid is their product)",
    )  # fmt: skip
    ap.add_argument(
        "--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
        help="run the sweep as Ray Tune trials: on a local Ray cluster started for it, or on the cluster "
        "at ADDRESS (auto, ray://head:10001); extra [ray]",
    )  # fmt: skip
    ap.add_argument("--ray-workers", type=cli.count(1), default=None, help="local Ray cluster CPUs (default: all)")
    ap.add_argument("--eval-episodes", type=cli.count(1), default=32)
    ap.add_argument("--eval-freq", type=cli.count(0), default=0, help="evaluate every N steps during training (0: off)")
    ap.add_argument("--checkpoint-freq", type=cli.count(0), default=0, help="save a checkpoint every N steps (0: off)")
    ap.add_argument("--tensorboard", default=None, metavar="DIR")
    ap.add_argument("--progress", action="store_true", help="show a progress bar")
    ap.add_argument(
        "--residual", type=cli.finite(0.0), default=None, metavar="NM",
        help="actions correct the driver's demand by up to NM N·m (0: actions are the torque itself; "
        "default: the entry's env_wrapper)",
    )  # fmt: skip
    a = ap.parse_args(argv)
    comps = {"off": [False], "on": [True], "both": [False, True]}[a.compensator]
    grid_hp = None
    if a.grid:
        from driveline_agents.sweep import parse_grid

        grid_hp = parse_grid(a.grid)
    if len(a.algo) > 1 or len(a.seed) > 1 or len(comps) > 1 or grid_hp or a.ray is not None:
        from driveline_agents import sweep

        per_run = {"--name": a.name, "--eval-freq": a.eval_freq, "--checkpoint-freq": a.checkpoint_freq,
                   "--tensorboard": a.tensorboard}  # fmt: skip
        given = [k for k, v in per_run.items() if v]
        if given:
            raise SystemExit(f"{', '.join(given)}: single runs only, not in a sweep")
        try:
            trials = sweep.grid(a.task, a.algo, a.seed, comps, grid_hp, _parse_hp(a.hp))
        except ValueError as e:
            raise SystemExit(str(e)) from None
        out = a.out or Path("results/sweep")
        sweep.sweep(
            a.task, trials, a.timesteps, out, n_envs=a.n_envs, backend=a.backend, eval_episodes=a.eval_episodes,
            residual=a.residual, ray_address=a.ray, ray_workers=a.ray_workers, progress=a.progress,
        )  # fmt: skip
        print((out / "sweep.md").read_text())
        return 0
    try:
        card = train(
            a.task, a.algo[0], a.timesteps, a.seed[0], a.n_envs, comps[0], a.backend, a.out or Path("agents/models"),
            a.name, _parse_hp(a.hp), a.eval_episodes, a.eval_freq, a.checkpoint_freq, a.tensorboard, a.progress,
            residual=a.residual, hyperparams=a.hyperparams, curve_points=a.curve_points, scale=train_scale(a.scale),
            curve_episodes=a.curve_episodes,
        )  # fmt: skip
    except (KeyError, FileNotFoundError) as e:
        raise SystemExit(str(e).strip("'\"")) from None
    print(json.dumps(card, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.train"))
