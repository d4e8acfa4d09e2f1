"""``render_mode="rgb_array"``: the current episode's signals drawn with matplotlib (extra ``[plot]``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled


def draw_episode(
    spec: dict[str, Any], history: list[tuple[float, ...]], size: tuple[int, int] = (640, 400)
) -> np.ndarray:
    """An (H, W, 3) uint8 image: vehicle acceleration or speed against the reference, and the
    engine torque, over the episode so far."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as e:  # pragma: no cover - depends on the installed extras
        raise DependencyNotInstalled('rendering needs matplotlib: pip install "driveline_env[plot]"') from e
    w, h = size
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    speed_task = spec["task"].startswith("SpeedTracking")
    if history:
        t, accel, ref, torque, speed = (np.asarray(c) for c in zip(*history, strict=True))
        ax1.plot(t, speed if speed_task else accel, label="vehicle")
        ax1.plot(t, ref, "--", label="reference")
        ax2.plot(t, torque, color="tab:red")
    ax1.set_ylabel("speed [m/s]" if speed_task else "accel [m/s²]")
    ax1.legend(loc="upper right", fontsize=7)
    ax2.set_ylabel("engine torque [N·m]")
    ax2.set_xlabel("time [s]")
    ax1.set_title(spec["task"], fontsize=9)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
