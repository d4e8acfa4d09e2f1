"""RLlib's single-agent EnvRunner, pointing each runner at its own simulator server (extra ``[rllib]``).

``env_config["backends"] = ["grpc://host-a:50051", "grpc://host-b:50051", ...]``: EnvRunner k
(1, 2, ...; 0 is the local one) steps its batch on ``backends[(k - 1) % len(backends)]``
(the local runner on ``backends[0]``). RLlib hands its vector entry point the env config without
the runner's index, hence a runner class rather than an env creator.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner


def checked_backends(env_config: Mapping[str, Any]) -> list[str] | None:
    """The env config's ``backends`` (None when it gives none), refused if empty or given together
    with ``backend``."""
    backends = env_config.get("backends")
    if backends is None:
        return None
    if "backend" in env_config:
        raise ValueError("give backend (every runner) or backends (one per runner), not both")
    if not backends:
        raise ValueError("backends: an empty list (give at least one grpc://HOST:PORT)")
    return list(backends)


def backend_for(backends: list[str], worker_index: int) -> str:
    """The backend of EnvRunner ``worker_index``: round robin over ``backends``."""
    return backends[max(worker_index - 1, 0) % len(backends)]


class DrivelineEnvRunner(SingleAgentEnvRunner):
    """A ``SingleAgentEnvRunner`` whose env config's ``backends`` list resolves to this runner's
    ``backend`` before the env is made."""

    def make_env(self) -> None:
        backends = checked_backends(self.config.env_config)
        if backends is not None:
            cfg = self.config.copy(copy_frozen=False)
            env_config: dict[str, Any] = {k: v for k, v in cfg.env_config.items() if k != "backends"}
            env_config["backend"] = backend_for(backends, self.worker_index)
            cfg.env_config = env_config
            cfg.freeze()
            self.config = cfg
        super().make_env()
