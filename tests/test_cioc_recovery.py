"""Reward recovery on a 2-D point-mass world with a known reward (Gaussian bumps + costs).

Demos are trajectory-optimised under the true reward from random starts and perturbed with the
Laplace noise of the CIOC model. Distances are position errors (m) averaged over time, then the
median over held-out starts (a start near a basin boundary can settle on another bump, which
would dominate a mean); the demos' paths are ~1.5 m long.
"""

import pytest
import torch

from irl_gym.cioc import GPCIOC, LinearCIOC, gp_stage_reward, linear_reward, optimize_actions, rollout
from irl_gym.cioc.toy import BumpWorld

T = 30


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_world() -> BumpWorld:
    return BumpWorld(centres=[[2.0, 2.0], [-2.0, 1.0], [0.0, -2.0], [1.5, -0.5]], bump_weights=[4.0, -3.0, 3.0, -2.0])


def make_data(world: BumpWorld, seed: int, train: int, held_out: int = 10):
    rng = torch.Generator().manual_seed(seed)
    demos = world.demos(world.random_starts(train, rng), T, rng)
    starts = world.random_starts(held_out, rng)
    held = world.demos(starts, T, rng)
    held_paths = torch.stack([rollout(world.dynamics, d.x0, d.actions) for d in held])[..., :2]
    return demos, starts, held, held_paths


def reoptimised_paths(world, reward, starts):
    return optimize_actions(world.dynamics, reward, starts, torch.zeros(T, 2, dtype=torch.float64)).states[..., :2]


def median_distance(a, b) -> float:
    """Median over starts of the time-averaged position distance of paths ``(N, T, 2)``."""
    return float((a - b).norm(dim=-1).mean(-1).median())


@pytest.fixture(scope="module")
def data():
    world = make_world()
    return (world, *make_data(world, seed=0, train=20))


def check_linear_recovery(world, demos, starts, held_paths):
    res = LinearCIOC(world.dynamics, world.features, demos, feature_names=world.feature_names).fit()
    truth = world.true_weights
    cosine = float(res.weights @ truth / (res.weights.norm() * truth.norm()))
    learned = reoptimised_paths(world, linear_reward(world.features, res.weights), starts)
    optimal = reoptimised_paths(world, world.reward, starts)
    assert res.converged and res.rho == 0.0
    assert cosine >= 0.95
    assert median_distance(learned, optimal) <= 0.1  # next to the true reward's own optimum
    # Against the noisy held-out demos: no worse than the true reward's optimum, plus 5 cm.
    assert median_distance(learned, held_paths) <= median_distance(optimal, held_paths) + 0.05


def test_linear_reward_is_recovered(data):
    world, demos, starts, _, held_paths = data
    check_linear_recovery(world, demos, starts, held_paths)


def position_linear(world):
    return lambda X, U, t: torch.cat([world.position_features(X, U, t), world.cost_features(X, U, t)], -1)


def check_gp_beats_linear(world, demos, starts, held, held_paths):
    # The bumps are not linear in position: a linear reward over (p_x, p_y) cannot express them.
    linear_feats = position_linear(world)
    lin = LinearCIOC(world.dynamics, linear_feats, demos).fit()
    gp_cioc = GPCIOC(world.dynamics, world.position_features, demos, linear_features=world.cost_features, num_inducing=32)
    gp = gp_cioc.fit(lin)
    assert gp.converged and gp.rho == 0.0
    gp_reward = gp_stage_reward(gp.gp, world.position_features, world.cost_features, gp.weights)
    d_lin = median_distance(reoptimised_paths(world, linear_reward(linear_feats, lin.weights), starts), held_paths)
    d_gp = median_distance(reoptimised_paths(world, gp_reward, starts), held_paths)
    assert d_gp < 0.5 * d_lin and d_gp <= 0.3
    # Held-out likelihood of the demos (no GP prior term), per demo.
    ll_lin = float(LinearCIOC(world.dynamics, linear_feats, held).loglik(lin.weights).mean())
    held_gp = GPCIOC(world.dynamics, world.position_features, held, linear_features=world.cost_features, num_inducing=2)
    held_gp.inducing = gp.gp.inducing
    params = torch.cat([gp.gp.values, gp.gp.log_lambda, torch.tensor([gp.gp.log_beta], dtype=torch.float64), gp.weights])
    ll_gp = float(held_gp.loglik(params).mean())
    assert ll_gp > ll_lin + 3.0


def test_gp_beats_linear_when_reward_is_nonlinear_in_features(data):
    world, demos, starts, held, held_paths = data
    check_gp_beats_linear(world, demos, starts, held, held_paths)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_recovery_over_seeds(seed):
    world = make_world()
    demos, starts, held, held_paths = make_data(world, seed=seed, train=30)
    check_linear_recovery(world, demos, starts, held_paths)
    check_gp_beats_linear(world, demos, starts, held, held_paths)


def select_on_point_mass(world, demos, gp_feats, mean_feats, grid):
    """Leave-one-group-out capacity selection of a GP residual over position on top of a linear
    mean ``mean_feats`` (so β = 0 is the linear fit on ``mean_feats``)."""
    from irl_gym.cioc.gp import select_capacity

    linear_fits = {}

    def fit(idx, beta):
        sub = [demos[i] for i in idx]
        if tuple(idx) not in linear_fits:
            linear_fits[tuple(idx)] = LinearCIOC(world.dynamics, mean_feats, sub).fit()
        lin = linear_fits[tuple(idx)]
        if beta == 0:
            return lin
        return GPCIOC(world.dynamics, gp_feats, sub, linear_features=mean_feats, num_inducing=16, beta=beta,
                      length_scale_prior=1.0).fit(lin, max_iter=150)

    def score(res, idx):
        val = [demos[i] for i in idx]
        if res.gp is None:
            return LinearCIOC(world.dynamics, mean_feats, val).loglik(res.weights)
        held = GPCIOC(world.dynamics, gp_feats, val, linear_features=mean_feats, num_inducing=2)
        held.inducing = res.gp.inducing
        g = res.gp
        with torch.no_grad():
            return held.loglik(torch.cat([g.values, g.log_lambda, torch.tensor([g.log_beta], dtype=torch.float64), res.weights]))

    return select_capacity(fit, score, groups=[i % 4 for i in range(len(demos))], grid=grid)


def test_capacity_selection_finds_linear_truth_linear_and_bumps_not(data):
    """Same demos (bump world), two reward models with a GP residual over position: with the bumps
    in the linear mean the truth *is* linear and the selection keeps (near-)linear; with a mean over
    position and costs only, the bumps are not linear and it picks a positive residual strength."""
    world, demos, *_ = data
    grid = (0.0, 0.01, 10.0)
    beta_lin, table_lin = select_on_point_mass(world, demos, world.position_features, world.features, grid)
    beta_bump, table_bump = select_on_point_mass(world, demos, world.position_features, position_linear(world), grid)
    assert beta_lin <= 0.01, table_lin
    lin_row = {r["beta"]: r for r in table_lin}
    assert lin_row[beta_lin]["val_loglik"] < lin_row[0.0]["val_loglik"] + 0.05  # (measured: +0.005 nats per demo)
    assert beta_bump >= 1.0, table_bump
    row = {r["beta"]: r for r in table_bump}
    assert row[beta_bump]["val_loglik"] > row[0.0]["val_loglik"] + 3.0 and row[beta_bump]["val_undefined"] == 0  # (measured: +8.4)
