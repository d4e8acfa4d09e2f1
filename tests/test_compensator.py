"""The inverse-simulation compensator through the Python package: simulate, Gymnasium and
the identified templates (the gRPC parity lives in test_grpc.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import driveline_env
from driveline_env import DrivelineVectorEnv, ident


def test_simulate_follows_the_linear_twin_more_closely() -> None:
    lin = driveline_env.simulate(100.0, torque_limits=(-100, 400), linear=True)
    off = driveline_env.simulate(100.0, torque_limits=(-100, 400))
    on = driveline_env.simulate(100.0, compensator=True)
    assert "command" in on and np.all(on["command"] == 100.0)
    assert np.all((on["te"] >= -100) & (on["te"] <= 400)) and on["te"].max() > 150
    rms = lambda r: float(np.sqrt(np.mean((r["accel"] - lin["accel"]) ** 2)))  # noqa: E731
    assert rms(on) < 0.3 * rms(off)
    with pytest.raises(ValueError, match="omega_b"):
        driveline_env.simulate(100.0, omega_b=30.0)
    with pytest.raises(ValueError, match="compensator"):
        driveline_env.simulate(100.0, compensator=True, linear=True)
    with pytest.raises(ValueError, match="omega_b"):
        driveline_env.simulate(100.0, compensator=True, omega_b=float("nan"))


def test_gymnasium_option_and_errors() -> None:
    env = gym.make("driveline_env/TipIn-v0", compensator=True)
    env.reset(seed=1)
    assert env.unwrapped.config["compensator"] is True
    assert env.unwrapped.config["omega_b"] == driveline_env._core.DEFAULT_OMEGA_B
    tes = []
    for k in range(80):
        _, reward, *_, info = env.step(np.array([0.4 if k < 50 else -1.0], dtype=np.float32))
        assert np.isfinite(reward)
        tes.append(info["engine_torque"])
    # Drive side to drive side: the command passes through; a tip-out to -100 N·m crosses the gap
    # and the compensator shapes the torque.
    assert max(abs(t - 250.0) for t in tes[1:50]) < 1e-3
    assert max(abs(t + 100.0) for t in tes[50:80]) > 20
    env.close()
    with pytest.raises(ValueError, match="compensator"):
        DrivelineVectorEnv("TipIn-v0", 2, compensator=1)
    with pytest.raises(ValueError, match="omega_b"):
        DrivelineVectorEnv("TipIn-v0", 2, compensator=True, omega_b=0)


def test_templates_shrink_with_the_compensator() -> None:
    t = ident.templates()
    assert t.plant.shape == t.compensated.shape == (27, len(ident.DESIGN_FREQUENCIES))
    for plane in ("nichols", "complex"):
        for z in t.sizes(plane):
            if 1.0 <= z["omega"] <= 15.0:
                assert z["area_on"] < z["area_off"], (plane, z)
                assert z["radius_on"] < z["radius_off"], (plane, z)
    both = ident.templates([5.0], ident.paper_inputs(2), source="both", levels=2)
    assert both.plant.shape == (8 + 2**5, 1)
    np.testing.assert_array_equal(both.plant[8:], both.compensated[8:])
    with pytest.raises(ValueError, match="source"):
        ident.templates(source="measured")
    with pytest.raises(ValueError, match="linear"):
        ident.identified_templates([1.0], linear=True, compensator=True)
