"""driveline_agents.mpc: the MPCs keep their constraints, predict the linear twin as it responds,
the hybrid variant estimates and predicts the backlash gap, and both beat PassThrough on TipIn."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from driveline_agents.benchmark import NAMED
from driveline_agents.controllers import PassThrough
from driveline_agents.evaluate import controller_factories, evaluate
from driveline_agents.mpc import GAP, MPC, NEG, POS, HybridMPC, condense, solve_time_summary
from driveline_agents.plant import BACKLASH_TWIST
from driveline_env import DrivelineVectorEnv, simulate

#: A step tip-in from rest (the pedal filter at 60 rad/s): the rate limit binds.
STEP = {"t0": 0.0, "t1": 400.0, "onset": 0.1, "zeta": 1.0, "omega_n": 60.0}
LASH = NAMED["TipIn"]["coast → drive −40 → 150 N·m"]


def commands(ctrl: MPC, venv: DrivelineVectorEnv, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The engine torque commands of one episode per instance ``(N, steps)`` and the previous
    command at reset ``(N,)``, as the env applies them (from the float32 actions)."""
    lo, hi = ctrl.limits
    obs, _ = venv.reset(seed=seed)
    ctrl.reset(obs)
    prev = obs[:, venv.spec_dict["observation"]["names"].index("prev_torque")].astype(float)
    out = []
    for _ in range(venv.spec_dict["episode_steps"]):
        a = ctrl.act(obs)
        assert a.dtype == np.float32 and a.shape == (venv.num_envs, 1)
        out.append(lo + (a[:, 0].astype(float) + 1.0) * 0.5 * (hi - lo))
        obs, *_ = venv.step(a)
    return np.stack(out, axis=1), prev


@pytest.mark.parametrize(
    ("cls", "compensator"), [(MPC, False), (MPC, True), (HybridMPC, False)], ids=["MPC", "MPC+comp", "hybrid"]
)
def test_constraints_hold_on_every_step_of_a_robust_task(cls: type[MPC], compensator: bool) -> None:
    # Random robust episodes plus a step tip-in (where the rate limit binds), 1 s each.
    for scenario in (None, STEP):
        venv = DrivelineVectorEnv("TipInRobust-v0", 6, compensator=compensator, episode_seconds=1.0, scenario=scenario)
        ctrl = cls.for_env(venv, rate_limit=3000.0)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            cmd, prev = commands(ctrl, venv, seed=3)
        venv.close()
        lo, hi = ctrl.limits
        assert np.all(cmd >= lo - 1e-6) and np.all(cmd <= hi + 1e-6)
        rate = np.abs(np.diff(np.concatenate([prev[:, None], cmd], axis=1), axis=1))
        step = 3000.0 * ctrl.period
        assert rate.max() <= step + 1e-3, rate.max()
        if scenario is STEP:
            assert rate.max() > 0.95 * step  # the limit is active, so the check above means something


def test_prediction_matches_the_linear_twin() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 1)
    ctrl = MPC.for_env(venv)
    venv.close()
    lay = ctrl.layout
    u_blocks = np.random.default_rng(0).uniform(-100.0, 400.0, lay.m)
    theta = np.zeros(lay.ntheta)
    theta[lay.i_one] = 1.0  # from rest, no disturbance
    states = ctrl.predict(theta, u_blocks)
    t = np.arange(lay.horizon) * ctrl.period
    sim = simulate(input=np.c_[t, lay.expand @ u_blocks], linear=True, duration=lay.horizon * ctrl.period)
    at = np.rint(np.arange(lay.horizon + 1) * ctrl.period * 1000.0).astype(int)  # 1 kHz samples
    accel = states[:, :7] @ ctrl.plant.c_accel
    # Tolerance: 0.5 % of the largest acceleration (the exact ZOH model against the core's integrator).
    assert np.max(np.abs(accel - sim["accel"][at])) < 5e-3 * np.max(np.abs(sim["accel"]))
    assert np.max(np.abs(states[:, 3] - sim["engine_speed"][at])) < 5e-3 * np.max(np.abs(sim["engine_speed"]))
    assert np.max(np.abs(accel)) > 1.0  # a real excitation


def test_the_hybrid_contact_model_is_the_twin_shifted_by_the_spring_offset() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 1, scenario=LASH)
    ctrl = HybridMPC.for_env(venv)
    obs, _ = venv.reset(seed=0)
    ctrl.reset(obs)
    venv.close()
    lay = ctrl.layout
    theta, ref = ctrl.theta(), ctrl.reference(obs)
    for side, sign in ((POS, 1.0), (NEG, -1.0)):
        seq = np.full((1, lay.horizon), side)
        hc, ft, fr, _, _ = condense(lay, ctrl.m_ad[seq], ctrl.m_bd[seq], ctrl.m_fd[seq], ctrl.m_w[seq], 1e-5)
        twin = theta.copy()
        twin[:, BACKLASH_TWIST] -= sign * ctrl.delta
        np.testing.assert_allclose(hc[0], ctrl.hc, rtol=1e-8, atol=1e-12 * np.abs(ctrl.hc).max())
        q_pwa, q_twin = ft[0] @ theta[0] + fr[0] @ ref[0], ctrl.ft @ twin[0] + ctrl.fr @ ref[0]
        np.testing.assert_allclose(q_pwa, q_twin, rtol=1e-7, atol=1e-9 * np.abs(q_twin).max())


def test_hybrid_estimates_and_predicts_the_gap_on_a_lash_crossing() -> None:
    # Coast (−40 N·m, the lash on the coast side) → drive 150 N·m: the lash crosses the gap.
    venv = DrivelineVectorEnv("TipIn-v0", 1, scenario=LASH, observe="full", episode_seconds=1.5)
    twist = venv.spec_dict["observation"]["names"].index("backlash_twist")
    ctrl = HybridMPC.for_env(venv)
    obs, _ = venv.reset(seed=0)
    ctrl.reset(obs)
    gap_steps, seen_gap, predicted_gap, errors = 0, 0, 0, []
    for _ in range(venv.spec_dict["episode_steps"]):
        true = float(obs[0, twist])
        a = ctrl.act(obs)  # filters this observation, then plans
        errors.append(abs(float(ctrl.s[0, BACKLASH_TWIST]) - true))
        if abs(true) < ctrl.alpha - 1e-3:
            gap_steps += 1
            seen_gap += int(ctrl.mode_now[0] == GAP)
        predicted_gap += int((ctrl.mode_seq[0] == GAP).any())
        obs, *_ = venv.step(a)
    linear = MPC.for_env(venv)
    venv.close()
    assert gap_steps >= 5  # the scenario crosses the lash
    assert seen_gap >= 0.9 * gap_steps, (seen_gap, gap_steps)  # the filter knows it is in the gap
    assert predicted_gap > gap_steps  # the plans predict the gap, from before it is entered
    assert max(errors) < 0.1 * ctrl.alpha, max(errors)  # the gap position is estimated, not assumed
    # The linear MPC has no gap in its model at all.
    assert not hasattr(linear, "mode_seq")


def test_hybrid_lands_the_lash_when_the_reference_moves_off_from_rest() -> None:
    # SpeedTracking-v1 seed 28 starts at rest with the lash in the gap: the hybrid used to postpone
    # its landing period after period (its plans' landing times were recomputed from the plan's own
    # shifted rollout), holding the vehicle while the reference rose (0.84 m/s behind, reward −51).
    venv = DrivelineVectorEnv("SpeedTracking-v1", 1, episode_seconds=4.0)
    names = venv.spec_dict["observation"]["names"]
    out = {}
    for cls in (MPC, HybridMPC):
        ctrl = cls.for_env(venv)
        obs, _ = venv.reset(seed=28)
        ctrl.reset(obs)
        err, total, gap = 0.0, 0.0, 0
        for _ in range(venv.spec_dict["episode_steps"]):
            err = max(err, abs(float(obs[0, names.index("vehicle_speed")] - obs[0, names.index("speed_ref")])))
            obs, r, *_ = venv.step(ctrl.act(obs))
            total += float(r[0])
            gap += int(getattr(ctrl, "mode_now", [POS])[0] == GAP)
        out[cls.name] = (err, total, gap)
    venv.close()
    err, total, gap = out["MPC-hybrid"]
    assert gap > 10  # the episode does start in the gap
    assert err < 0.15, out
    assert total >= out["MPC"][1], out  # at least as good as the linear MPC


def test_compensated_mpc_does_not_read_the_crossing_lag_as_a_disturbance() -> None:
    # A step tip-in from rest through the compensator: the plant is the twin, late by the gap
    # crossing. A filter that reads the lag as torque noise and a disturbance wound d up to −19 N·m
    # and overshot (reward −96, worse than the compensated pass-through's −39).
    scenario = {"t0": 0.0, "t1": 50.0, "onset": 0.2, "zeta": 1.0, "omega_n": 60.0}
    venv = DrivelineVectorEnv("TipIn-v0", 1, compensator=True, scenario=scenario, episode_seconds=1.0)
    rewards, dmax = {}, 0.0
    for cls in (PassThrough, MPC):
        ctrl = cls.for_env(venv)
        obs, _ = venv.reset(seed=0)
        ctrl.reset(obs)
        rewards[cls.name] = 0.0
        for _ in range(venv.spec_dict["episode_steps"]):
            obs, r, *_ = venv.step(ctrl.act(obs))
            rewards[cls.name] += float(r[0])
            if isinstance(ctrl, MPC):
                dmax = max(dmax, abs(float(ctrl.s[0, ctrl.i_d])))
    nominal = MPC.for_env(venv)
    venv.close()
    assert rewards["MPC"] > rewards["PassThrough"], rewards
    assert dmax < 5.0, dmax
    # Where the compensator's model is not the plant (randomised parameters) the filter keeps its noise.
    robust = DrivelineVectorEnv("TipInRobust-v0", 1, compensator=True)
    assert nominal.sigmas == MPC.COMPENSATED_SIGMAS and MPC.for_env(robust).sigmas == (20.0, 0.5)
    robust.close()


def test_both_beat_pass_through_on_tip_in() -> None:
    base = evaluate(PassThrough.for_env, "TipIn-v0", 32)
    for cls in (MPC, HybridMPC):
        s = evaluate(cls.for_env, "TipIn-v0", 32)
        assert s.finite and s.reward > base.reward and s.rms_jerk < base.rms_jerk, (cls.name, s, base)
        assert s.tracking_rmse < base.tracking_rmse, (cls.name, s, base)


def test_registration_solve_times_and_argument_errors() -> None:
    table = controller_factories()
    assert "MPC" in table and "MPC-hybrid" in table
    venv = DrivelineVectorEnv("SpeedTracking-v0", 3, episode_seconds=0.2)
    ctrl = table["MPC"](venv)
    commands(ctrl, venv, seed=0)
    summary = solve_time_summary(ctrl.solve_times, ctrl.period)
    assert summary["steps"] == 20 and 0 < summary["median"] <= summary["p99"]
    assert summary["fits_period"] == (summary["p99"] < ctrl.period)
    with pytest.raises(ValueError, match="no solve times"):
        solve_time_summary([])
    with pytest.raises(TypeError, match="unknown cost weights"):
        MPC.for_env(venv, weights={"speed": 1.0})
    with pytest.raises(TypeError):
        MPC.for_env(venv, horizon=0.5)
    with pytest.raises(ValueError, match="rate_limit"):
        MPC.for_env(venv, rate_limit=-1.0)
    with pytest.raises(ValueError, match="blocks"):
        MPC.for_env(venv, blocks=(1, 0, 2))
    venv.close()
