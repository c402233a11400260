"""Planner calibration's projection: the least standardised change that satisfies every constraint."""

import itertools

import numpy as np
import pytest

from irl_gym.trajectory.calibration import project_cost


def _reference(w0, G, c, scale):
    """The same quadratic programme by enumerating active sets: for each subset of constraints held with equality,
    the nearest point on their intersection (a linear solve); the nearest of those that meets every constraint."""
    v0, H = w0 * scale, G / scale
    best = None
    for mask in itertools.product([False, True], repeat=len(G)):
        A, b = H[list(mask)], c[list(mask)]
        v = v0 if not len(A) else v0 + A.T @ np.linalg.lstsq(A @ A.T, b - A @ v0, rcond=None)[0]
        if np.all(H @ v >= c - 1e-9) and (best is None or np.linalg.norm(v - v0) < np.linalg.norm(best - v0)):
            best = v
    return best / scale


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_is_the_nearest_point_that_meets_every_constraint(seed):
    rng = np.random.default_rng(seed)
    d, K = 6, 4
    w0 = rng.normal(size=d)
    G = rng.normal(size=(K, d))
    c = np.abs(rng.normal(size=K))  # margins > 0: at least some constraints bind at w0
    scale = rng.uniform(0.2, 3.0, size=d)
    p = project_cost(w0, G, c, scale)
    assert p.violation <= 1e-8 and np.all(G @ p.cost_weights >= c - 1e-8)
    ref = _reference(w0, G, c, scale)
    np.testing.assert_allclose(p.cost_weights, ref, atol=1e-7)
    assert p.change == pytest.approx(np.linalg.norm((p.cost_weights - w0) * scale))
    assert p.start_norm == pytest.approx(np.linalg.norm(w0 * scale))
    assert 1 <= p.active <= K


def test_constraints_that_already_hold_leave_the_weights_alone():
    w0 = np.array([1.0, -2.0, 0.5])
    G = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # w0 . g = 1 and 2
    p = project_cost(w0, G, 0.0, np.ones(3))
    np.testing.assert_array_equal(p.cost_weights, w0)
    assert p.change == 0.0 and p.active == 0


def test_the_scale_decides_which_weight_moves():
    """One constraint on the sum of two weights: the move goes to the weight whose feature has the larger spread
    per unit of standardised weight (the cheaper one to move), in proportion 1 / scale²."""
    w0 = np.zeros(2)
    p = project_cost(w0, np.array([[1.0, 1.0]]), 1.0, np.array([1.0, 2.0]))
    dw = p.cost_weights - w0
    assert dw.sum() == pytest.approx(1.0)
    assert dw[0] / dw[1] == pytest.approx(4.0)


def test_bad_shapes_and_scales_are_refused():
    with pytest.raises(ValueError, match="gaps must be"):
        project_cost(np.zeros(3), np.zeros((2, 4)), 0.0, np.ones(3))
    with pytest.raises(ValueError, match="scale must be positive"):
        project_cost(np.zeros(2), np.zeros((1, 2)), 0.0, np.array([1.0, 0.0]))
