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

from driveline_agents import cli

ALGOS = ("ppo", "sac", "td3")
#: Defaults per algorithm (overridable with ``--hp key=value``).
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {"n_steps": 256, "batch_size": 1024, "learning_rate": 3e-4, "gamma": 0.99, "n_epochs": 10},
    "sac": {"learning_rate": 3e-4, "batch_size": 256, "gamma": 0.99, "buffer_size": 200_000, "learning_starts": 2000},
    "td3": {"learning_rate": 1e-3, "batch_size": 256, "gamma": 0.99, "buffer_size": 200_000, "learning_starts": 2000},
}
#: Held-out evaluation seeds start here (training instances use seed, seed + 1, ...).
EVAL_SEED = 1_000_000


def residual_torque(obs: np.ndarray, actions: np.ndarray, spec: dict[str, Any], scale: float) -> np.ndarray:
    """The environment actions for agent actions in [−1, 1] read as corrections of up to ``scale``
    N·m on the driver's demand (``residual``: the agent starts from the pass-through baseline,
    which the off-policy learners' random exploration otherwise never finds)."""
    names = list(spec["observation"]["names"])
    lo, hi = (float(v) for v in spec["action"]["torque_limits"])
    demand = np.asarray(obs, dtype=float)[:, names.index("demand")]
    te = demand + scale * np.clip(np.asarray(actions, dtype=float).reshape(len(demand)), -1.0, 1.0)
    return np.clip(2.0 * (te - lo) / (hi - lo) - 1.0, -1.0, 1.0).astype(np.float32).reshape(-1, 1)


def residual_env(venv: Any, scale: float) -> Any:
    """``venv`` (a ``DrivelineVecEnv``) with residual actions (see ``residual_torque``)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ResidualAction(VecEnvWrapper):
        def reset(self) -> np.ndarray:
            self._obs = self.venv.reset()
            return self._obs

        def step_async(self, actions: np.ndarray) -> None:
            self.venv.step_async(residual_torque(self._obs, actions, self.venv.spec_dict, scale))

        def step_wait(self) -> Any:
            obs, rew, done, infos = self.venv.step_wait()
            self._obs = obs
            return obs, rew, done, infos

    return ResidualAction(venv)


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


def _algo_class(algo: str) -> Any:
    import stable_baselines3 as sb3

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


#: The constructor arguments ``make_model`` sets itself, not hyper-parameters.
_FIXED = {"self", "policy", "env", "seed", "verbose", "tensorboard_log", "device", "_init_setup_model"}


def check_hp(algo: str, hp: dict[str, Any]) -> None:
    """``ValueError`` naming the hyper-parameters ``algo``'s SB3 class does not take (checked
    before any environment is made; SB3 would raise a ``TypeError`` after)."""
    import inspect

    known = set(inspect.signature(_algo_class(algo).__init__).parameters) - _FIXED
    unknown = sorted(set(hp) - known)
    if unknown:
        raise ValueError(f"unknown {algo} hyper-parameter(s) {unknown}; known: {', '.join(sorted(known))}")


def make_model(algo: str, env: Any, seed: int, hp: dict[str, Any], tensorboard: str | None = None) -> Any:
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = {**HYPERPARAMS[algo], **hp}
    cls = _algo_class(algo)
    if algo == "td3":
        # ``action_noise``: the standard deviation of TD3's Gaussian exploration noise.
        std = float(kwargs.pop("action_noise", 0.1))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(1), std * np.ones(1))
    try:
        return cls("MlpPolicy", env, seed=seed, verbose=0, tensorboard_log=tensorboard, device="cpu", **kwargs)
    except (AssertionError, TypeError) as e:
        # SB3 checks hyper-parameter values with asserts (a learning rate that is a string).
        raise ValueError(f"{algo} hyper-parameters {hp}: {e}") from None


class SB3Policy:
    """A saved agent behind the controllers' interface: ``reset(obs, mask)``, ``act(obs)``."""

    def __init__(
        self, model: Any, obs_rms: Any, clip_obs: float, eps: float, name: str, residual: float = 0.0,
        spec: dict[str, Any] | None = None,
    ) -> None:  # fmt: skip
        self.model, self.obs_rms, self.clip_obs, self.eps, self.name = model, obs_rms, clip_obs, eps, name
        self.residual, self.spec = residual, spec

    def reset(self, obs: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Stateless (MLP policies)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        raw = np.asarray(obs, dtype=np.float64)
        x = raw
        if self.obs_rms is not None:
            x = np.clip((x - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.eps), -self.clip_obs, self.clip_obs)
        a, _ = self.model.predict(x.astype(np.float32), deterministic=True)
        a = np.asarray(a, dtype=np.float32).reshape(len(x), -1)
        if self.residual:
            if self.spec is None:
                raise ValueError("a residual agent needs the task's spec")
            return residual_torque(raw, a, self.spec, self.residual)
        return a


def load_agent(path: Path | str) -> SB3Policy:
    """The agent saved in ``path`` (a directory with ``model.zip``, ``vecnormalize.pkl``, ``card.json``)."""
    import pickle

    import stable_baselines3 as sb3

    path = Path(path)
    card = json.loads((path / "card.json").read_text())
    cls = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[card["algo"]]
    model = cls.load(path / "model.zip", device="cpu")
    obs_rms, clip, eps = None, 10.0, 1e-8
    norm = path / "vecnormalize.pkl"
    if norm.exists():
        with norm.open("rb") as f:
            vn = pickle.load(f)
        obs_rms, clip, eps = vn.obs_rms, vn.clip_obs, vn.epsilon
    residual = float(card.get("residual", 0.0))
    spec = None
    if residual:
        from driveline_env import task_spec_dict

        spec = task_spec_dict(card["task"], card.get("options", {}))
    return SB3Policy(model, obs_rms, clip, eps, card.get("name", path.name), residual, spec)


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
    timesteps: int,
    seed: int = 0,
    n_envs: int = 16,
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
    residual: float = 0.0,
    threads: int | None = None,
    report: Callable[[dict[str, float]], None] | None = None,
    report_freq: int = 0,
) -> dict[str, Any]:
    """Trains one agent and (with ``out``) saves it; returns its card. Torch runs on
    ``torch_threads`` threads (small MLPs gain nothing from more, and the environment engine
    wants the cores); the engine on ``threads`` (default: all cores; results do not depend on
    it). ``residual`` > 0: actions are corrections of up to that many N·m on the driver's demand
    (see ``residual_torque``). ``report`` (with ``report_freq`` > 0) is called every
    ``report_freq`` env steps with the timesteps so far and the mean reward per env step since
    the last call (how a Ray Tune trial reports progress to its scheduler)."""
    import torch

    hp = dict(hp or {})
    check_hp(algo, hp)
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

    env = VecNormalize(make_env(n_envs, seed), gamma=0.99)
    model = make_model(algo, env, seed, hp, tensorboard)
    name = name or f"{algo}_{task.split('-')[0].lower()}{'_comp' if compensator else ''}_s{seed}"
    target = None if out is None else Path(out) / name
    callbacks = []
    eval_env = None
    if eval_freq > 0:
        eval_env = VecNormalize(
            make_env(min(eval_episodes, 16), EVAL_SEED),
            training=False,
            norm_reward=False,
        )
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
        "hyperparameters": {**HYPERPARAMS[algo], **hp},
        "seed": seed,
        "n_envs": n_envs,
        "timesteps": int(model.num_timesteps),
        "wall_seconds": round(wall, 1),
        "machine": f"{platform.machine()}, {platform.system()}",
        "normalize": {"obs": True, "reward": True, "gamma": 0.99},
        "torch_threads": torch_threads,
        "residual": residual,
    }
    if target is not None:
        target.mkdir(parents=True, exist_ok=True)
        model.save(target / "model.zip")
        env.save(str(target / "vecnormalize.pkl"))
        (target / "card.json").write_text(json.dumps(card, indent=2) + "\n")
        policy = load_agent(target)
    else:
        spec = (env.venv.venv if residual else env.venv).spec_dict
        policy = SB3Policy(model, env.obs_rms, env.clip_obs, env.epsilon, name, residual, spec)
    score = evaluate(lambda v: policy, task, eval_episodes, seed=EVAL_SEED, backend=backend, **opts)
    card["evaluation"] = {"episodes": eval_episodes, "seed": EVAL_SEED, **score.as_dict()}
    if target is not None:
        (target / "card.json").write_text(json.dumps(card, indent=2) + "\n")
    env.close()
    if eval_env is not None:
        eval_env.close()
    return card


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m driveline_agents.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="TipIn-v0")
    ap.add_argument("--algo", nargs="+", default=["ppo"], choices=ALGOS, help="several: a sweep over them")
    ap.add_argument("--timesteps", type=cli.count(1), default=400_000)
    ap.add_argument("--seed", nargs="+", type=cli.count(0), default=[0], help="several: a sweep over them")
    ap.add_argument("--n-envs", type=cli.count(1), default=16)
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
        "--residual", type=cli.finite(0.0), default=0.0, metavar="NM",
        help="actions correct the driver's demand by up to NM N·m (0: actions are the torque itself)",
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
    card = train(
        a.task, a.algo[0], a.timesteps, a.seed[0], a.n_envs, comps[0], a.backend, a.out or Path("agents/models"),
        a.name, _parse_hp(a.hp), a.eval_episodes, a.eval_freq, a.checkpoint_freq, a.tensorboard, a.progress,
        residual=a.residual,
    )  # fmt: skip
    print(json.dumps(card, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "python -m driveline_agents.train"))
