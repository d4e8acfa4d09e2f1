"""Gymnasium conformance and semantics of DrivelineEnv / DrivelineVectorEnv (in-process backend)."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import driveline_env
from driveline_env import DrivelineEnv, DrivelineVectorEnv

IDS = driveline_env.TASK_IDS
#: Gymnasium's own warning for an id with a newer version (SpeedTracking-v0): expected, not ours.
OUT_OF_DATE = r".*is out of date.*"


def pass_through(env, obs: np.ndarray) -> np.ndarray:
    """Engine torque = driver demand, as actions in [-1, 1]."""
    k = env.observation_names.index("demand")
    return ((obs[..., k] + 100.0) / 500.0 * 2.0 - 1.0).astype(np.float32).reshape(-1, 1)


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes_without_warnings(env_id: str) -> None:
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (1,)


def test_registered_ids_and_spaces() -> None:
    assert set(IDS) == {
        "driveline_env/TipIn-v0",
        "driveline_env/TipInRobust-v0",
        "driveline_env/SpeedTracking-v1",
        "driveline_env/SpeedTrackingRobust-v1",
        "driveline_env/SpeedTracking-v0",
        "driveline_env/SpeedTrackingRobust-v0",
    }
    # As Gymnasium versions an env: the old version stays and says that a newer one exists.
    with pytest.warns(DeprecationWarning, match="upgrading to version `v1`"):
        gym.make("driveline_env/SpeedTracking-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym.make("driveline_env/SpeedTracking-v1")
    env = gym.make("driveline_env/TipIn-v0")
    assert env.unwrapped.observation_names == [
        "engine_speed",
        "wheel_speed",
        "accel",
        "jerk",
        "demand",
        "accel_ref",
        "prev_torque",
    ]
    full = gym.make("driveline_env/SpeedTracking-v0", observe="full")
    assert full.observation_space.shape == (17,)
    assert np.all(np.isfinite(full.observation_space.low)) and np.all(np.isfinite(full.observation_space.high))


def test_make_vec_with_vector_entry_point() -> None:
    venv = gym.make_vec("driveline_env/TipIn-v0", num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, DrivelineVectorEnv)
    assert venv.num_envs == 8
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = venv.reset(seed=3)
    assert obs.shape == (8, 7) and obs.dtype == np.float32
    actions = venv.action_space.sample()
    obs, rew, term, trunc, info = venv.step(actions)
    names = driveline_env.info_names()
    assert rew.shape == (8,) and term.dtype == np.bool_ and set(info) == set(names) | {"_" + n for n in names}
    assert info["_accel"].all()
    # Each column under its own name: instance 2 is a DrivelineEnv reset with seed 3 + 2.
    single = DrivelineEnv("TipIn-v0")
    single.reset(seed=5)
    info_2 = single.step(actions[2])[4]
    assert {n: float(info[n][2]) for n in names} == info_2


def rollout(env: gym.Env, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    history, rewards = [obs], []
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(pass_through(env.unwrapped, obs))
        history.append(obs)
        rewards.append(r)
    return np.array(history), np.array(rewards)


def test_same_seed_same_trajectory_different_seed_different() -> None:
    env = gym.make("driveline_env/TipInRobust-v0")
    a, ra = rollout(env, 7, 50)
    b, rb = rollout(env, 7, 50)
    c, _ = rollout(env, 8, 50)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("env_id", ["driveline_env/TipInRobust-v0", "driveline_env/SpeedTracking-v0"])
def test_vector_rows_equal_single_envs(env_id: str) -> None:
    n, steps, seed = 6, 40, 100
    venv = DrivelineVectorEnv(driveline_env.options.task_name(env_id), n)
    obs, _ = venv.reset(seed=seed)
    vec_hist, vec_rew = [obs], []
    for _ in range(steps):
        obs, r, *_ = venv.step(pass_through(venv, obs))
        vec_hist.append(obs)
        vec_rew.append(r)
    vec_hist, vec_rew = np.array(vec_hist), np.array(vec_rew)
    for i in (0, 3, 5):
        single, rew = rollout(gym.make(env_id), seed + i, steps)
        np.testing.assert_array_equal(vec_hist[:, i], single)
        np.testing.assert_array_equal(vec_rew[:, i], rew)


def test_thread_count_does_not_change_results() -> None:
    results = []
    for threads in (1, 2):
        venv = DrivelineVectorEnv("TipIn-v0", 600, threads=threads)
        obs, _ = venv.reset(seed=1)
        for _ in range(30):
            obs, r, *_ = venv.step(pass_through(venv, obs))
        results.append((obs, r))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_returned_arrays_never_change_and_are_recycled_once_dropped() -> None:
    # The extension writes a step's outputs into arrays of earlier steps that nothing refers to
    # any more; anything still held (a result, a view of one, a tensor-like buffer export) stays
    # as it was returned.
    venv = DrivelineVectorEnv("TipIn-v0", 64, episode_seconds=0.05)
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    held = []
    for k in range(40):
        obs, rew, term, trunc, info = venv.step(rng.uniform(-1, 1, (64, 1)))
        if k % 7 == 0:
            kept = (obs, rew, term, trunc, info["jerk_rms_sq"], memoryview(info["engine_torque"]))
            held.append((kept, [np.array(a, copy=True) for a in kept]))
    for kept, copies in held:
        for a, c in zip(kept, copies, strict=True):
            np.testing.assert_array_equal(np.asarray(a), c)
    # Dropped results are reused: the batch's raw step returns arrays it returned before.
    batch = venv._batch
    seen = set()
    for _ in range(6):
        out = batch.step(np.zeros(64, dtype=np.float32))
        seen.add(out[0].__array_interface__["data"][0])
        del out
    assert len(seen) <= 3, "dropped output arrays were not written again"


def test_next_step_autoreset() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 2, episode_seconds=0.03)
    venv.reset(seed=0)
    for _ in range(3):
        _, rew, term, trunc, _ = venv.step(np.zeros((2, 1)))
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, _ = venv.step(np.ones((2, 1)))  # reset step: the action is ignored
    assert (rew == 0).all() and not trunc.any()
    fresh = DrivelineVectorEnv("TipIn-v0", 2, episode_seconds=0.03)
    fresh.reset(seed=0)
    for _ in range(3):
        fresh.step(np.zeros((2, 1)))
    # The new episode continues each instance's RNG stream; it starts in equilibrium.
    assert np.all(np.abs(obs[:, 2]) < 1e-5)


def test_same_step_autoreset_reports_final_obs() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 3, episode_seconds=0.02, autoreset_mode="same_step")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    venv.reset(seed=5)
    venv.step(np.zeros((3, 1)))
    obs, rew, term, trunc, info = venv.step(np.zeros((3, 1)))
    assert trunc.all()
    assert info["_final_obs"].all() and info["final_obs"].dtype == object
    final = np.stack(info["final_obs"])
    assert final.shape == (3, 7) and not np.array_equal(final, obs)
    assert "accel" in info["final_info"] and info["_final_info"].all()
    assert (rew < 0).all()
    obs2, rew2, _, trunc2, info2 = venv.step(np.zeros((3, 1)))
    assert not trunc2.any() and "final_obs" not in info2


def test_disabled_autoreset_and_reset_mask() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 2, episode_seconds=0.02, autoreset_mode=AutoresetMode.DISABLED)
    obs0, _ = venv.reset(seed=1)
    venv.step(np.zeros((2, 1)))
    obs, _, _, trunc, _ = venv.step(np.zeros((2, 1)))
    assert trunc.all()
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 1)))
    obs_m, _ = venv.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs_m[1], obs[1])
    assert not np.array_equal(obs_m[0], obs[0])
    with pytest.raises(RuntimeError):
        venv.step(np.zeros((2, 1)))
    venv.reset(seed=[1, 2], options={"reset_mask": np.array([False, True])})
    venv.step(np.zeros((2, 1)))


def test_bad_inputs_raise_and_leave_the_batch_usable() -> None:
    venv = DrivelineVectorEnv("TipIn-v0", 4)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((4, 1)))
    obs, _ = venv.reset(seed=2)
    state = venv.plant_state().copy()
    for bad, match in [
        (np.zeros((3, 1)), "shape"),
        (np.zeros((4, 2)), "shape"),
        (np.array([[0.0], [np.nan], [0.0], [0.0]]), "finite"),
        (np.array([[0.0], [0.0], [np.inf], [0.0]]), "finite"),
        ("abc", "numbers"),
    ]:
        with pytest.raises(ValueError, match=match):
            venv.step(bad)
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": [1, 0, 1, 0]})
    with pytest.raises(ValueError, match="unknown reset option"):
        venv.reset(options={"colour": 1})
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=-1)
    # Seeds the engine cannot take say what a seed must be (they were OverflowErrors and, for a
    # string, a seed list of its characters).
    for seed, error, match in [
        (2**64 - 2, ValueError, r"seed must be in \[0, 2\*\*64 - 4\]"),
        ([1, 2, 3, 2**64], ValueError, r"seeds must be ints in \[0, 2\*\*64\)"),
        (1.5, TypeError, "seed must be an int, a sequence of 4 ints or None, got float"),
        ("abcd", TypeError, "got str"),
        ({0: 1}, TypeError, "got dict"),
    ]:
        with pytest.raises(error, match=match):
            venv.reset(seed=seed)
    np.testing.assert_array_equal(venv.plant_state(), state)
    venv.step(np.zeros((4, 1)))
    venv.reset(seed=2**64 - 4)  # the largest base seed for 4 instances


def test_overlapping_calls_from_two_threads_say_why() -> None:
    """A step releases the GIL, so another thread's call can meet it: that call is a RuntimeError
    saying so (PyO3's own message was "Already borrowed"), and the batch steps on."""
    import threading
    import time

    n = 200_000  # a step of tens of milliseconds
    venv = DrivelineVectorEnv("TipIn-v0", n)
    venv.reset(seed=0)
    started, done = threading.Event(), []

    def long_step() -> None:
        started.set()
        done.append(venv.step(np.zeros(n, dtype=np.float32))[0].shape)

    t = threading.Thread(target=long_step)
    t.start()
    started.wait()
    time.sleep(0.002)
    with pytest.raises(RuntimeError, match="in use by another thread's call"):
        for _ in range(1000):  # until one lands inside the other thread's step
            venv.step(np.zeros(n, dtype=np.float32))
            if done:
                break
    t.join()
    assert done == [(n, 7)]
    venv.step(np.zeros(n, dtype=np.float32))
    # Reads meet the step the same way (they said PyO3's "Already mutably borrowed").
    b = venv._batch
    for read in (lambda: b.num_envs, lambda: b.spec, lambda: repr(b), b.plant_state, lambda: pickle.dumps(b)):
        done.clear()
        t = threading.Thread(target=long_step)
        started.clear()
        t.start()
        started.wait()
        time.sleep(0.002)
        with pytest.raises(RuntimeError, match="in use by another thread's call"):
            while not done:
                read()
        t.join()
    assert b.num_envs == n
    venv.close()


def test_finite_actions_past_float32s_range_are_clipped_like_others() -> None:
    """A float64 action too large for float32 (1e40) is clipped into [-1, 1] like 1e30, not made
    inf (an error, after NumPy's overflow warning); NaN and inf are still errors."""
    envs = [DrivelineVectorEnv("TipIn-v0", 3) for _ in range(2)]
    for e in envs:
        e.reset(seed=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        big = envs[0].step(np.array([1e40, -1e300, 0.5]))
    same = envs[1].step(np.array([1.0, -1.0, 0.5], dtype=np.float32))
    for x, y in zip(big[:4], same[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    for bad in (np.inf, -np.inf, np.nan):
        with pytest.raises(ValueError, match="finite"):
            envs[0].step(np.array([0.0, bad, 0.0]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"colour": 1}, "unknown option `colour`"),
        ({"params": {"Ks": -1.0}}, "Ks"),
        ({"params": {"Ks": float("nan")}}, "params"),
        ({"lag_tau": -1}, "lag_tau"),
        ({"randomize": {"Jeq": [2, 1]}}, "randomize"),
        ({"noise": {"nope": 0.1}}, "noise"),
        ({"observe": "everything"}, "observe"),
        ({"reward_weights": {"track": -1}}, "reward_weights"),
        ({"control_period": 0}, "control_period"),
        ({"autoreset_mode": "sometimes"}, "autoreset_mode"),
    ],
)
def test_invalid_options_name_the_option(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DrivelineVectorEnv("TipIn-v0", 2, **kwargs)


def test_unknown_task_and_bad_sizes() -> None:
    from driveline_env.sb3 import DrivelineVecEnv

    with pytest.raises(gym.error.Error):
        gym.make("driveline_env/Nope-v0")
    with pytest.raises(ValueError, match="unknown task"):
        DrivelineEnv("Nope-v0")
    with pytest.raises(ValueError, match="num_envs"):
        DrivelineVectorEnv("TipIn-v0", 0)
    with pytest.raises(TypeError):
        DrivelineVectorEnv("TipIn-v0", 2.5)
    # Negative sizes and thread counts are ValueErrors that say so (they were OverflowErrors), in
    # the binding as in the classes; 0 threads is an error, not one thread.
    with pytest.raises(ValueError, match="num_envs must be at least 1, got -1"):
        DrivelineVectorEnv("TipIn-v0", -1)
    with pytest.raises(ValueError, match="num_envs must be at least 1, got -3"):
        driveline_env._core.BatchEnv("TipIn-v0", -3)
    for threads in (0, -1):
        with pytest.raises(ValueError, match=f"threads must be at least 1 \\(None: one per core\\), got {threads}"):
            DrivelineVectorEnv("TipIn-v0", 2, threads=threads)
    with pytest.raises(TypeError, match="threads must be an int or None, got float"):
        DrivelineVectorEnv("TipIn-v0", 2, threads=1.5)
    with pytest.raises(ValueError, match=r"seed must be an int in \[0, 2\*\*64\)"):
        DrivelineVecEnv("TipIn-v0", n_envs=2, seed=2**64)
    with pytest.raises(ValueError, match="autoreset_mode"):
        DrivelineEnv("TipIn-v0", autoreset_mode="same_step")


def test_single_env_episode_end_and_render() -> None:
    env = gym.make("driveline_env/TipIn-v0", render_mode="rgb_array", episode_seconds=0.05)
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(np.array([0.2], dtype=np.float32))
        assert isinstance(r, float) and not term
    assert trunc
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0], dtype=np.float32))
    env.reset()
    env.step(np.array([0.0], dtype=np.float32))


def test_info_fields_select_the_info_dict_and_bad_ones_say_why() -> None:
    """``info_fields`` on the single and vector envs: the info dict holds those fields, in that
    order, with the values of the full dict; an iterator works like a list (read once); rendering
    still has what it draws; bad selections are typed errors that name the problem."""
    from driveline_env.sb3 import DrivelineVecEnv

    fields = ["jerk_peak", "accel"]
    full = DrivelineEnv("TipIn-v0", episode_seconds=0.05)
    some = DrivelineEnv("TipIn-v0", episode_seconds=0.05, info_fields=iter(fields), render_mode="rgb_array")
    none = DrivelineEnv("TipIn-v0", episode_seconds=0.05, info_fields=())
    assert some.info_fields == fields and none.info_fields == [] and full.info_fields == full.info_names
    for e in (full, some, none):
        e.reset(seed=3)
    for k in range(5):
        a = np.array([0.3 * k - 0.5], dtype=np.float32)
        outs = [e.step(a) for e in (full, some, none)]
        assert list(outs[1][4]) == fields and outs[2][4] == {}
        assert all(outs[1][4][f] == outs[0][4][f] for f in fields)
        np.testing.assert_array_equal(outs[1][0], outs[0][0])
    assert some.render().std() > 0
    vec = DrivelineVectorEnv("TipIn-v0", 2, info_fields=(f for f in fields))
    vec.reset(seed=1)
    assert set(vec.step(np.zeros((2, 1), dtype=np.float32))[4]) == {*fields, *("_" + f for f in fields)}
    bad: list[tuple[object, type[Exception], str]] = [
        (["accel", 3], TypeError, r"names \(str\), got 3 \(int\)"),
        (["accel", ["jerk"]], TypeError, r"names \(str\), got \['jerk'\] \(list\)"),
        (7, TypeError, "sequence of names, got int"),
        ("accel", ValueError, "not the string"),
        (["nope"], ValueError, 'unknown info field "nope"'),
        (["accel", "accel"], ValueError, "twice"),
    ]
    for selection, error, match in bad:
        with pytest.raises(error, match=match):
            DrivelineEnv("TipIn-v0", info_fields=selection)
        with pytest.raises(error, match=match):
            DrivelineVectorEnv("TipIn-v0", 2, info_fields=selection)
        with pytest.raises(error, match=match):
            DrivelineVecEnv("TipIn-v0", n_envs=2, info_fields=selection)
    for e in (full, some, none, vec):
        e.close()


def test_options_change_the_dynamics() -> None:
    base = rollout(gym.make("driveline_env/TipIn-v0"), 3, 60)[0]
    stiff = rollout(gym.make("driveline_env/TipIn-v0", params={"Ks": 20000.0}), 3, 60)[0]
    noisy = rollout(gym.make("driveline_env/TipIn-v0", noise=1.0), 3, 60)[0]
    assert not np.array_equal(base, stiff)
    assert not np.array_equal(base, noisy)
    # Noise touches only the measured channels.
    np.testing.assert_array_equal(base[:, 4:6], noisy[:, 4:6])


@pytest.mark.parametrize("env_id", IDS)
def test_default_wrappers_raise_no_warnings(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", OUT_OF_DATE, DeprecationWarning)
        env = gym.make(env_id)
        env.reset(seed=0)
        for _ in range(3):
            env.step(env.action_space.sample())
        env.close()


def test_single_step_path_validates_like_the_batch() -> None:
    from driveline_env import _core

    batch = _core.BatchEnv("TipIn-v0", 2, 0, "{}", 1)
    batch.reset(None, None)
    with pytest.raises(ValueError, match="batch of one"):
        batch.step1(0.0)
    env = gym.make("driveline_env/TipIn-v0")
    env.reset(seed=0)
    for bad in (np.array([np.inf], np.float32), float("nan")):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    # The fast path (float32 array) and the general one (a Python float) agree.
    a = gym.make("driveline_env/TipIn-v0")
    b = gym.make("driveline_env/TipIn-v0")
    a.reset(seed=4)
    b.reset(seed=4)
    for k in range(50):
        u = 0.3 * np.sin(0.2 * k)
        ra, rb = a.step(np.array([u], np.float32)), b.step(float(np.float32(u)))
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:] == rb[1:]


def test_time_aware_observation_with_max_episode_steps() -> None:
    """The README's recipe for wrappers that need ``max_episode_steps``: with it set to the
    episode's steps, ``TimeLimit`` truncates on the env's own last step, and the time is the
    observation's last entry."""
    from gymnasium.wrappers import TimeAwareObservation

    env = TimeAwareObservation(gym.make("driveline_env/TipIn-v0", episode_seconds=0.05, max_episode_steps=5))
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 0.0
    for k in range(1, 6):
        obs, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert obs[-1] == k and not terminated and truncated == (k == 5)
    with pytest.raises(RuntimeError):
        env.unwrapped.step(np.zeros(1, dtype=np.float32))  # the env's own episode ended too
