"""Tabular models of Gymnasium toy-text envs (FrozenLake, Taxi, CliffWalking) and float32 transition input."""

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

from irl_gym.demos import Demonstrations, Episode
from irl_gym.tabular import (
    FiniteMDP,
    MaxEntConfig,
    gymnasium_reward,
    hard_value_iteration,
    maxent_irl,
    occupancy,
    paths_from_demonstrations,
    soft_value_iteration,
)

ENVS = [
    ("FrozenLake-v1", {}, None),
    ("FrozenLake-v1", {"is_slippery": False}, None),
    ("Taxi-v4", {}, None),
    ("CliffWalking-v1", {"is_slippery": True}, 50),
]


def _expected_terminal(env) -> set[int]:
    base = env.unwrapped
    if hasattr(base, "locs"):  # Taxi: the passenger delivered, the taxi at the destination
        out = set()
        for s in range(base.observation_space.n):
            row, col, pas, dest = base.decode(s)
            if pas == dest and (row, col) == tuple(base.locs[dest]):
                out.add(s)
        return out
    if hasattr(base, "desc"):  # FrozenLake: holes and the goal
        return set(np.flatnonzero(np.isin(base.desc.ravel(), [b"H", b"G"])).tolist())
    return {base.observation_space.n - 1}  # CliffWalking: the goal corner


@pytest.mark.parametrize("env_id, kwargs, horizon", ENVS)
def test_transitions_rewards_and_start_equal_the_env_table(env_id, kwargs, horizon):
    env = gym.make(env_id, **kwargs)
    base = env.unwrapped
    mdp = FiniteMDP.from_gymnasium(env, horizon=horizon)
    R = gymnasium_reward(env)
    S, A = base.observation_space.n, base.action_space.n
    assert (mdp.n_states, mdp.n_actions) == (S, A)
    assert mdp.horizon == (horizon or env.spec.max_episode_steps)
    terminal = _expected_terminal(env)
    assert set(np.flatnonzero(mdp.absorbing_states()).tolist()) == terminal

    dense = mdp.to_dense()
    np.testing.assert_allclose(dense.sum(axis=2), 1.0, atol=1e-12)
    for s in range(S):
        for a in range(A):
            if s in terminal:  # absorbing: every action stays, nothing more is earned
                assert dense[s, a, s] == 1.0 and R[s, a] == 0.0
                continue
            want, r = np.zeros(S), 0.0
            for p, s2, rew, _ in base.P[s][a]:
                want[s2] += p
                r += p * rew
            np.testing.assert_allclose(dense[s, a], want, atol=1e-12, err_msg=f"P[{s}][{a}]")
            assert R[s, a] == pytest.approx(r, abs=1e-12)
    np.testing.assert_allclose(mdp.initial_dist, base.initial_state_distrib)
    assert mdp.features.shape == (S, S) and mdp.feature_names[3] == "s=3"


def _rollout_returns(env, policy, n, seed):
    """Episode returns of the time-varying ``(H, S, A)`` policy in the real env, cut at ``H`` steps."""
    rng = np.random.default_rng(seed)
    H = policy.shape[0]
    out = np.empty(n)
    for i in range(n):
        s, _ = env.reset(seed=seed + i)
        total = 0.0
        for t in range(H):
            s, r, term, trunc, _ = env.step(int(rng.choice(policy.shape[2], p=policy[t, s])))
            total += r
            if term or trunc:
                break
        out[i] = total
    return out


@pytest.mark.parametrize("env_id, kwargs, beta, n", [("FrozenLake-v1", {}, 100.0, 1500), ("Taxi-v4", {}, 10.0, 400)])
def test_predicted_return_matches_rollouts_in_the_env(env_id, kwargs, beta, n):
    env = gym.make(env_id, **kwargs)
    mdp = FiniteMDP.from_gymnasium(env)
    R = gymnasium_reward(env)
    _, _, pi = soft_value_iteration(mdp, beta * R)
    D, _ = occupancy(mdp, pi)
    predicted = sum(float((D[t][:, None] * pi[t] * R).sum()) for t in range(mdp.horizon))
    returns = _rollout_returns(env, np.ascontiguousarray(pi), n, seed=123)
    se = returns.std(ddof=1) / np.sqrt(n)
    assert abs(returns.mean() - predicted) < 4 * se + 1e-9, (returns.mean(), predicted, se)
    # the planned policy is a real one (not a trivially zero return)
    assert predicted > (0.5 if env_id.startswith("Frozen") else 7.0)


def _greedy_episode(env, policy, seed, ep_id=0):
    """Run an ``(H, S)`` int policy in the env; returns the irl-gym Episode."""
    s, _ = env.reset(seed=seed)
    obs, acts, rews = [s], [], []
    for t in range(policy.shape[0]):
        a = int(policy[t, s])
        s, r, term, trunc, _ = env.step(a)
        obs.append(s), acts.append(a), rews.append(r)
        if term or trunc:
            break
    return Episode(np.array(obs), np.array(acts), np.array(rews), term, trunc, seed=seed, id=ep_id)


def test_maxent_from_optimal_demos_recovers_a_reward_that_reaches_the_goal():
    env = gym.make("FrozenLake-v1", is_slippery=False)
    mdp = FiniteMDP.from_gymnasium(env)
    R = gymnasium_reward(env)
    _, _, expert = hard_value_iteration(mdp, -R, discount=0.9)  # discounted: the shortest route
    demos = Demonstrations(tuple(_greedy_episode(env, expert, seed=i, ep_id=i) for i in range(5)),
                           env.observation_space, env.action_space)
    assert all(ep.terminated and ep.rewards.sum() == 1.0 and len(ep) == 6 for ep in demos)
    paths = paths_from_demonstrations(demos, mdp)
    assert all(s.shape == (101,) and a.shape == (100,) and (s[6:] == 15).all() for s, a in paths)

    zero = _greedy_episode(env, hard_value_iteration(mdp, np.zeros(16))[2], seed=0)
    assert zero.rewards.sum() == 0.0  # without a learned reward the planner does not find the goal

    result = maxent_irl(mdp, paths, MaxEntConfig(max_iter=300))
    learned = result.reward(mdp)
    assert learned.shape == (16,)
    _, _, greedy = hard_value_iteration(mdp, -learned)
    ep = _greedy_episode(env, greedy, seed=0)
    assert ep.terminated and ep.rewards.sum() == 1.0 and ep.observations[-1] == 15


def test_paths_from_demonstrations_refuses_what_it_cannot_use():
    env = gym.make("FrozenLake-v1", is_slippery=False)
    mdp = FiniteMDP.from_gymnasium(env)
    # a truncated 2-step episode: no terminal state to pad with
    short = Episode(np.array([0, 1, 2]), np.array([2, 2]), np.zeros(2), False, True, id=3)
    with pytest.raises(ValueError, match=r"episode 3: 2 < H = 100 steps"):
        paths_from_demonstrations([short], mdp)
    # a step the deterministic lake cannot make (right from 0 lands in 1, not 4)
    jump = Episode(np.array([0, 4]), np.array([2]), np.zeros(1), True, False, id=1)
    with pytest.raises(ValueError, match=r"episode 1: step 0 \(s=0, a=2\) -> s'=4 has probability 0"):
        paths_from_demonstrations([jump], mdp)
    long = Episode(np.zeros(102, dtype=int), np.zeros(101, dtype=int), np.zeros(101), False, True, id=0)
    with pytest.raises(ValueError, match="101 steps exceed the MDP's horizon H = 100"):
        paths_from_demonstrations([long], mdp)
    boxy = Episode(np.zeros((3, 2)), np.array([0, 0]), np.zeros(2), False, True, id=0)
    with pytest.raises(ValueError, match="observations must be a 1-D array of Discrete ids"):
        paths_from_demonstrations([boxy], mdp)


def test_from_gymnasium_refuses_envs_without_a_table():
    with pytest.raises(ValueError, match="CartPole-v1: the unwrapped env has no transition table P"):
        FiniteMDP.from_gymnasium(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="CliffWalking-v1 has no time limit"):
        FiniteMDP.from_gymnasium(gym.make("CliffWalking-v1"))


# ------------------------------------------------------------------------------------ float32 transitions
def _float32_mdp_input(seed=0, S=40, A=3):
    rng = np.random.default_rng(seed)
    T = (rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.5)).astype(np.float32)
    T[:, :, 0] += np.float32(1e-3)
    T /= T.sum(axis=2, keepdims=True)  # normalised in float32: rows sum to 1 only to float32 precision
    return T


def test_float32_rows_are_accepted_to_their_precision_and_renormalised():
    T32 = _float32_mdp_input()
    S, A, _ = T32.shape
    off = np.abs(T32.astype(np.float64).sum(axis=2) - 1.0)
    assert off.max() > 1e-8  # these rows fail a float64 tolerance
    p0 = np.full(S, 1 / S, dtype=np.float32)
    for mdp in (
        FiniteMDP.from_dense(T32, p0, 5),
        FiniteMDP.from_csr(sp.csr_array(T32.reshape(S * A, S)), A, p0, 5),
        FiniteMDP.from_sparse(
            np.broadcast_to(np.arange(S), (S, A, S)).copy(), T32, p0, 5
        ),
    ):
        dense = mdp.to_dense()
        assert dense.dtype == np.float64
        np.testing.assert_allclose(dense.sum(axis=2), 1.0, atol=1e-14)  # renormalised in float64
        np.testing.assert_allclose(dense, T32, rtol=4 * np.finfo(np.float32).eps * S, atol=0)
        assert abs(mdp.initial_dist.sum() - 1.0) < 1e-14


def test_row_off_by_1e3_is_refused_naming_the_state_and_action():
    T32 = _float32_mdp_input()
    T32[7, 2, 0] += np.float32(1e-3)
    with pytest.raises(ValueError, match=r"P\(\. \| s=7, a=2\) sums to 1\.00\d+ \(off by \+0\.001\), "
                                         r"expected 1 within [\d.e-]+ for float32"):
        FiniteMDP.from_dense(T32, np.full(40, 1 / 40), 5)


def test_float64_rows_keep_the_strict_tolerance():
    T = _float32_mdp_input().astype(np.float64)
    T /= T.sum(axis=2, keepdims=True)
    FiniteMDP.from_dense(T, np.full(40, 1 / 40), 5)
    T[3, 0, 0] += 1e-6
    msg = r"s=3, a=0\) sums to 1\.00000\d+ \(off by \+1e-06\), expected 1 within 1e-08 for float64"
    with pytest.raises(ValueError, match=msg):
        FiniteMDP.from_dense(T, np.full(40, 1 / 40), 5)


def test_previous_obs_features_hold_both_observations_and_repeat_the_final_one_when_absorbing():
    from irl_gym.features import ObservationActionFeatures, make_feature_map

    env = gym.make("FrozenLake-v1")
    phi = ObservationActionFeatures(env.observation_space, env.action_space, previous_obs=True, absorbing_indicator=True)
    assert phi.names[-16:] == tuple(f"prev_obs[{i}]" for i in range(16)) and phi.dim == 16 + 4 + 1 + 16
    x = phi(3, 1, 7)
    assert x[7] == 1 and x[16 + 1] == 1 and x[-16 + 3] == 1 and x.sum() == 3
    assert np.array_equal(phi.batch(np.array([3, 5]), np.array([1, 0]), np.array([7, 9])), np.stack([x, phi(5, 0, 9)]))
    a = phi.absorbing(x)
    assert a[-16 + 7] == 1 and a[-16 + 3] == 0 and a[:16].argmax() == 7 and a[16:20].sum() == 0 and a[20] == 1
    assert make_feature_map(phi.config()).names == phi.names
    with pytest.raises(ValueError, match="previous_obs=True needs use_next_obs=True"):
        ObservationActionFeatures(env.observation_space, env.action_space, use_next_obs=False, previous_obs=True)


def test_shaped_tabular_reward_keeps_the_discounted_optimal_policy_and_pays_its_potential_difference(tmp_path):
    """Potential shaping with the reward's own optimal value: in the model the best action's expected shaped
    reward is 0 in every state and the greedy one-step policy is the discounted optimal policy of the plain
    reward; in the env the wrapper pays r(s') + g Phi(s') - Phi(s), and nothing after a terminal step."""
    from irl_gym.recording import record_demos
    from irl_gym.demos import load
    from irl_gym.tabular.env_learn import learn_tabular, optimal_value
    from wrappers import LearnedReward

    env = gym.make("FrozenLake-v1")
    d = load(record_demos("FrozenLake-v1", "random", episodes=6, seed=0, out=tmp_path / "fl"))
    plain, _ = learn_tabular(d, env)
    g = 0.9
    shaped, report = learn_tabular(d, env, shaping_gamma=g)
    assert report["shaping_gamma"] == g
    mdp = FiniteMDP.from_gymnasium(env)
    S, A, T = mdp.n_states, mdp.n_actions, mdp.transitions
    r = plain.weights[:S]
    V = optimal_value(mdp, r, g)
    best = ((T @ r) + g * (T @ V)).reshape(A, S)
    assert not np.allclose(r, 0) and np.ptp(V) > 0
    one_step = (T @ shaped.weights[:S]).reshape(A, S) + shaped.weights[-S:][None, :]
    assert np.abs(one_step.max(axis=0)).max() < 1e-6 * (1 + np.abs(V).max())
    assert np.array_equal(one_step.argmax(axis=0), best.argmax(axis=0))
    wrapped = LearnedReward(gym.make("FrozenLake-v1"), shaped, terminal="absorbing", gamma=g, horizon=100)
    s, _ = wrapped.reset(seed=3)
    for _ in range(100):
        s2, rew, term, trunc, _ = wrapped.step(int(wrapped.action_space.sample()))
        assert rew == pytest.approx(r[s2] + g * V[s2] - V[s], abs=1e-6 * (1 + np.abs(V).max()))
        if term or trunc:
            break
        s = s2
    assert term  # a random walk on the 4x4 lake ends in a hole or the goal within 100 steps at this seed
    with pytest.raises(ValueError, match="shaping_gamma"):
        learn_tabular(d, env, shaping_gamma=1.0)
