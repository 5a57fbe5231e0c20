"""The Gymnasium environment (twipr_bringup.gym): the checker, seeding, an LQR episode,
the vectorised form."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import twipr_bringup.gym  # noqa: F401  (registers the id)
from twipr_bringup.gym import ENV_ID, LqrPolicy, TwiprBalanceEnv


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|infinity):UserWarning")
@pytest.mark.parametrize("observation", ["estimate", "sensors"])
def test_env_checker_passes(observation):
    env = TwiprBalanceEnv(duration=0.1, observation=observation)
    check_env(env, skip_render_check=True)
    env.close()


def test_sensor_observations_leave_the_run_as_it_is():
    traces = {}
    for observation in ("estimate", "sensors"):
        env = TwiprBalanceEnv(duration=0.05, observation=observation)
        obs, info = env.reset(seed=5)
        states, seen = [info["state"]], [obs]
        for _ in range(10):
            obs, *_, info = env.step(np.array([0.05, 0.05]))
            states.append(info["state"])
            seen.append(obs)
        env.close()
        traces[observation] = (np.array(states), np.array(seen))
    assert np.array_equal(traces["estimate"][0], traces["sensors"][0])
    sensors = traces["sensors"][1]
    assert sensors.shape == (11, 8)
    assert abs(np.median(sensors[:, 5]) - 9.81) < 0.5  # accelerometer z: gravity [m/s^2]
    assert np.all(sensors[:, 6:] == np.round(sensors[:, 6:]))  # encoder counts


def test_seed_is_the_projects_noise_seed_and_reproducible():
    env = TwiprBalanceEnv(duration=0.05)
    runs = []
    for seed in (3, 3, 4):
        obs, info = env.reset(seed=seed)
        assert info["seed"] == seed
        trace = [obs]
        for _ in range(10):
            trace.append(env.step(np.zeros(2))[0])
        runs.append(np.array(trace))
    env.close()
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])


def test_scripted_lqr_policy_balances_the_whole_episode():
    env = gym.make(ENV_ID, duration=2.0)
    obs, info = env.reset(seed=0)
    policy = LqrPolicy()
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += reward
        steps += 1
    env.close()
    assert truncated and not terminated
    assert steps == round(2.0 / 2.5e-3) and total == steps
    assert abs(info["state"][1]) < 0.05  # [rad] upright at the end


def test_no_action_falls_and_terminates():
    env = TwiprBalanceEnv(duration=3.0)
    env.reset(seed=0)
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):
        _, reward, terminated, truncated, _ = env.step(np.zeros(2))
        steps += 1
    env.close()
    assert terminated and not truncated and reward == 0.0 and steps < 1200


def test_vectorised_envs_step_together():
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", duration=0.05)
    obs, _ = envs.reset(seed=[1, 2])
    assert obs.shape == (2, 7)
    obs, rewards, term, _, _ = envs.step(np.zeros((2, 2)))
    assert obs.shape == (2, 7) and rewards.tolist() == [1.0, 1.0] and not term.any()
    envs.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="duration"):
        TwiprBalanceEnv(duration=0)
    with pytest.raises(ValueError, match="observation"):
        TwiprBalanceEnv(observation="camera")
