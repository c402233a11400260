"""Exact MaxEnt IRL (Ziebart et al. 2008) and Maximum Causal Entropy IRL on finite MDPs.

The model (lecture eq. 13.12): ``p(xi | w) ∝ exp(-beta * w^T phi(xi))`` with ``phi(xi) = sum_{t<H} phi(s_t[, a_t])``.
Its log-likelihood gradient (eq. 13.13) is

    grad_w log p(xi_D | w) = -beta * [phi_D - E_{p(xi|w)} phi(xi)],

where ``E_{p(xi|w)} phi`` is computed exactly: a soft backward pass (:func:`~irl_gym.tabular.planning.soft_policy`)
and a forward occupancy pass from the demonstrations' start states (or, with ``backend="adjoint"``, one
backward pass that carries the expected features still to come, :mod:`irl_gym.tabular._adjoint`). ``causal=True`` (default) is MCE IRL
(Ziebart 2010; imitation's ``MCEIRL``), ``causal=False`` the trajectory-level MaxEnt of 2008; they coincide on
deterministic MDPs.

**Sign convention.** The linear variant takes and returns *cost* weights ``w`` (cost ``U = w^T phi``, as in
the lecture; reward ``r = -beta U``). The neural variant takes a torch module mapping features to a
*reward* ``f(phi)`` (as :class:`irl_gym.rewards.NeuralReward` and imitation's reward nets do);
its per-step reward is ``beta * f(phi)``.

Several demonstrations, on one MDP or on several (e.g. one map each), are handled as one disjoint-union
MDP (:meth:`FiniteMDP.union`), so one iteration costs one backward and one forward pass over all maps.

Example:
    >>> import numpy as np
    >>> from irl_gym.tabular import MaxEntConfig, maxent_irl, random_mdp, sample_paths, soft_value_iteration
    >>> rng = np.random.default_rng(0)
    >>> mdp = random_mdp(30, 3, 3, 8, rng, n_features=4)
    >>> _, _, pi = soft_value_iteration(mdp, -mdp.linear_cost(np.array([1.0, -1.0, 0.5, 0.0])))
    >>> result = maxent_irl(mdp, sample_paths(mdp, pi, 200, rng), MaxEntConfig(max_iter=50))
    >>> result.cost_weights.shape
    (4,)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from irl_gym.tabular.mdp import FiniteMDP, Path
from irl_gym.tabular.paths import check_path, demo_visitation, feature_counts
from irl_gym.tabular import _adjoint, _fast
from irl_gym.tabular.planning import start_distribution, forward_visitation, reward_as, soft_policy, use_fast
from irl_gym.rewards import LinearReward


def _use_adjoint(backend: str, causal: bool) -> bool:
    """``backend="adjoint"``: the backward-only recursion of :mod:`irl_gym.tabular._adjoint` (causal only)."""
    if backend != "adjoint":
        return False
    if not causal:
        raise ValueError('backend="adjoint" implements the causal (MCE) backup only; use backend="exact"')
    if not _fast.HAVE_NUMBA:
        raise ValueError('backend="adjoint" needs numba (pip install numba)')
    return True


@dataclass(frozen=True)
class MaxEntConfig:
    """Hyper-parameters of :func:`maxent_irl`.

    Attributes:
        beta: rationality ``beta`` of ``p(xi|w) ∝ exp(-beta w^T phi(xi))``; 0 is random, large is optimal.
        causal: MCE IRL (soft backup ``E V'``) if True, MaxEnt 2008 (``log E exp V'``) if False.
        learning_rate: step size of the optimiser (ascent on the mean log-likelihood per path).
        optimizer: ``"adam"`` or ``"sgd"`` (plain gradient ascent, eq. 13.13).
        max_iter: maximum number of iterations (each: one backward and one forward pass).
        tol: stop when ``||phi_D - E phi||_inf < tol`` (feature counts per path).
        l2: ridge penalty ``l2/2 ||w||^2`` (linear) or weight decay (neural).
        use_demo_starts: model paths start from the demonstrations' empirical start states (exact gradient);
            if False, from each MDP's ``initial_dist`` (imitation's choice).
        policy_dtype: storage of the ``(H, S, A)`` soft policy between the passes (float32 halves memory).
        merge_duplicate_actions: count paths by their states, not their action labels: actions of a state
            with the same successor distribution are one choice, so each gets ``-log(multiplicity)`` added to
            its reward (:meth:`FiniteMDP.duplicate_action_counts`). Without it, an absorbing goal state with
            ``A`` actions gives the model a ``log A`` per-step bonus for arriving early, which biases the
            learned costs. False reproduces imitation's ``MCEIRL`` model.
        backend: ``"auto"`` (default), ``"exact"``, ``"fast"`` or ``"adjoint"``: how the soft backward and forward
            passes run (:mod:`irl_gym.tabular.planning`; ``"fast"`` stores transition probabilities as float32, so
            expected feature counts move by ~1e-7 relative; ``"auto"`` picks it for MDPs with ``>= 2**20``
            transitions). ``"adjoint"`` (linear variant; the neural one needs per-state counts and runs
            ``"fast"``): the same float32 numerics in one backward pass that carries the expected future features
            instead of storing the policy (:mod:`irl_gym.tabular._adjoint`; no ``(H, S, A)`` buffer, about a third
            of the memory at ``S = 1e6``, but 3-12x slower on the random benchmark MDPs, see
            ``scripts/bench_tabular.py``).
    """

    beta: float = 1.0
    causal: bool = True
    learning_rate: float = 0.05
    optimizer: str = "adam"
    max_iter: int = 500
    tol: float = 1e-3
    l2: float = 0.0
    use_demo_starts: bool = True
    policy_dtype: str = "float32"
    merge_duplicate_actions: bool = True
    backend: str = "auto"

    def __post_init__(self) -> None:
        if not self.beta > 0:
            raise ValueError(f"MaxEntConfig.beta must be > 0, got {self.beta}")
        if self.optimizer not in ("adam", "sgd"):
            raise ValueError(f"MaxEntConfig.optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
        if not self.learning_rate > 0 or self.max_iter < 0 or self.tol < 0 or self.l2 < 0:
            raise ValueError("MaxEntConfig: learning_rate must be > 0 and max_iter, tol, l2 >= 0")
        if self.policy_dtype not in ("float32", "float64"):
            raise ValueError(f"MaxEntConfig.policy_dtype must be 'float32' or 'float64', got {self.policy_dtype!r}")
        if self.backend not in ("auto", "exact", "fast", "adjoint"):
            raise ValueError(
                f"MaxEntConfig.backend must be 'auto', 'exact', 'fast' or 'adjoint', got {self.backend!r}"
            )


@dataclass
class MaxEntResult:
    """What :func:`maxent_irl` learned.

    Attributes:
        cost_weights: ``(d,)`` cost weights ``w`` (linear variant), else None.
        reward_net: the trained torch module (neural variant), else None.
        feature_names: names of the ``d`` features (None if the MDP has none).
        beta: the rationality used; the planner's reward is ``-beta w^T phi`` (or ``beta f(phi)``).
        converged: the feature gap fell below ``tol``.
        n_iter: iterations run.
        history: per iteration, ``"gap"`` (``||phi_D - E phi||_inf``) and ``"log_likelihood"``
            (mean over paths of ``sum_t log pi_t(a_t | s_t)``, the causal likelihood up to dynamics terms;
            with ``merge_duplicate_actions`` the probability of the merged choice).
        expected_features: ``(d,)`` ``E phi`` under the final reward; ``demo_features``: ``phi_D``.
    """

    cost_weights: np.ndarray | None
    reward_net: object | None
    feature_names: tuple[str, ...] | None
    beta: float
    converged: bool
    n_iter: int
    demo_features: np.ndarray
    expected_features: np.ndarray
    history: dict[str, list[float]] = field(default_factory=dict)

    def reward(self, mdp: FiniteMDP) -> np.ndarray:
        """The learned per-step reward on ``mdp``: ``(S,)`` or ``(S, A)``."""
        return _reward(mdp, self.cost_weights, self.reward_net, self.beta)[0]

    def to_reward_model(self):
        """An :class:`irl_gym.rewards.LinearReward` with reward ``-beta w^T phi`` (linear variant only)."""

        if self.cost_weights is None:
            raise ValueError("to_reward_model: the neural variant's reward is result.reward_net itself")
        names = self.feature_names or tuple(f"phi[{i}]" for i in range(len(self.cost_weights)))
        return LinearReward.from_cost_weights(self.beta * self.cost_weights, names)


def _reward(mdp: FiniteMDP, w, net, beta: float, base: np.ndarray | None = None):
    """Per-step reward (numpy, float64; plus a fixed ``base``) and, for the neural variant, the torch tensor."""
    if net is None:
        return _add_base(-beta * mdp.linear_cost(w), base), None
    import torch  # lazy: heavy dependency, imported where used

    param = next(net.parameters())
    x = torch.as_tensor(mdp.features.reshape(-1, mdp.n_features), dtype=param.dtype, device=param.device)
    f = net(x).reshape(mdp.features.shape[:-1])
    return _add_base(beta * f.detach().cpu().double().numpy(), base), f


def _add_base(reward: np.ndarray, base: np.ndarray | None) -> np.ndarray:
    if base is None:
        return reward
    return (reward[:, None] if reward.ndim == 1 else reward) + base


def maxent_gradient(
    mdp: FiniteMDP,
    cost_weights: np.ndarray,
    demo_features: np.ndarray,
    *,
    beta: float = 1.0,
    causal: bool = True,
    start_dist: np.ndarray | None = None,
    policy_dtype: type = np.float32,
    backend: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """One exact MaxEnt / MCE gradient (eq. 13.13): soft backward pass, forward pass, contraction.

    Args:
        mdp: MDP with features ``(S, d)`` or ``(S, A, d)``.
        cost_weights: ``(d,)`` cost weights ``w``.
        demo_features: ``(d,)`` mean demonstration feature counts ``phi_D``.
        start_dist: start distribution of the model's paths (default ``mdp.initial_dist``).
        policy_dtype: storage dtype of the soft policy (float32: ``4 H S A`` bytes).
        backend: ``"auto"``, ``"exact"``, ``"fast"`` (:mod:`irl_gym.tabular.planning`) or ``"adjoint"``
            (:func:`irl_gym.tabular._adjoint.expected_features`: one backward pass carrying ``E phi`` to come, no
            policy buffer and no forward pass; float32 transitions as ``"fast"``). The fast path keeps
            per-state counts only (for ``(S, d)`` features) and writes its policy into a buffer kept with the
            MDP's cached layout (``4 H S A`` bytes, reused by the next call; :func:`irl_gym.tabular._fast.release`
            frees it): fresh pages cost more than the passes on large MDPs.

    Returns:
        ``grad (d,) = -beta (phi_D - E phi)`` (ascent direction of the log-likelihood) and ``E phi (d,)``.
    """
    reward = -beta * mdp.linear_cost(cost_weights)
    if _use_adjoint(backend, causal):
        expected, _ = _adjoint.expected_features(
            _adjoint.layout(mdp), reward_as(mdp, reward), mdp.discount, mdp.horizon, mdp.features,
            start_distribution(mdp, start_dist),
        )
    elif use_fast(mdp, backend, causal):
        lay = _fast.layout(mdp)
        buf = _fast.workspace(lay, (mdp.horizon, mdp.n_actions, mdp.n_states), policy_dtype)
        pol, _ = _fast.backward(lay, reward_as(mdp, reward), mdp.discount, mdp.horizon, out=buf)
        per_action = mdp.features.ndim == 3
        counts = _fast.forward(lay, pol, start_distribution(mdp, start_dist), per_action)
        expected = feature_counts(mdp, counts.T) if per_action else counts[0] @ mdp.features
    else:
        policy, _ = soft_policy(mdp, reward, causal=causal, dtype=policy_dtype, backend="exact")
        expected = feature_counts(mdp, forward_visitation(mdp, policy, start_dist, backend="exact"))
    return -beta * (np.asarray(demo_features) - expected), expected


def _as_problems(mdps, paths) -> tuple[list[FiniteMDP], list[Sequence[Path]]]:
    if isinstance(mdps, FiniteMDP):
        return [mdps], [paths]
    mdps = list(mdps)
    if len(mdps) != len(paths):
        raise ValueError(f"paths must hold one list of paths per MDP: {len(mdps)} MDPs, {len(paths)} lists")
    return mdps, [list(p) for p in paths]


def maxent_irl(
    mdps: FiniteMDP | Sequence[FiniteMDP],
    paths: Sequence[Path] | Sequence[Sequence[Path]],
    config: MaxEntConfig = MaxEntConfig(),
    *,
    init_weights: np.ndarray | None = None,
    reward_net=None,
) -> MaxEntResult:
    """Learn a reward by maximising the (causal) MaxEnt likelihood of demonstration paths.

    Args:
        mdps: one MDP, or several with the same ``A``, ``H`` and feature layout (e.g. one per map).
        paths: for one MDP, its list of ``(states, actions)`` paths; for several, one list per MDP.
        config: hyper-parameters (:class:`MaxEntConfig`).
        init_weights: ``(d,)`` initial cost weights (default zeros; linear variant).
        reward_net: a torch ``nn.Module`` (or an :class:`irl_gym.rewards.NeuralReward`) mapping features
            ``(N, d)`` to rewards ``(N,)`` or ``(N, 1)``; trained in place with torch's Adam (or SGD, per
            ``config.optimizer``). If None, the linear variant.

    Returns:
        A :class:`MaxEntResult`.
    """
    mdp_list, path_lists = _as_problems(mdps, paths)
    for i, m in enumerate(mdp_list):
        if m.features is None:
            raise ValueError(f"mdps[{i}] has no features; maxent_irl learns a reward over features")
    n_paths = np.array([len(p) for p in path_lists], dtype=np.float64)
    if n_paths.min() < 1:
        raise ValueError("paths: every MDP needs at least one demonstration path")
    share = n_paths / n_paths.sum()
    visits = [demo_visitation(m, p) for m, p in zip(mdp_list, path_lists)]
    union, offsets = FiniteMDP.union(mdp_list, share)
    demo_counts = np.concatenate([wi * c for wi, (c, _) in zip(share, visits)])
    if config.use_demo_starts:
        start = np.concatenate([wi * s0 for wi, (_, s0) in zip(share, visits)])
    else:
        start = union.initial_dist
    demo_features = feature_counts(union, demo_counts)
    # (t, state, action) of every demonstration step in union coordinates, for the log-likelihood
    steps = [
        (np.arange(m.horizon), off + s, a)
        for m, off, p in zip(mdp_list, offsets, path_lists)
        for s, a in (check_path(m, q) for q in p)
    ]
    t_idx, s_idx, a_idx = (np.concatenate(z) for z in zip(*steps))

    if reward_net is not None and hasattr(reward_net, "module") and not hasattr(reward_net, "parameters"):
        reward_net = reward_net.module  # an irl_gym.rewards.NeuralReward
    if reward_net is None:
        w = np.zeros(union.n_features) if init_weights is None else np.array(init_weights, dtype=np.float64)
        if w.shape != (union.n_features,):
            raise ValueError(f"init_weights must have shape ({union.n_features},), got {w.shape}")
        m1, m2 = np.zeros_like(w), np.zeros_like(w)
    else:
        import torch  # lazy: heavy dependency, imported where used

        w = None
        opt_cls = torch.optim.SGD if config.optimizer == "sgd" else torch.optim.Adam
        optim = opt_cls(reward_net.parameters(), lr=config.learning_rate, weight_decay=config.l2)

    dtype = np.dtype(config.policy_dtype).type
    base = -np.log(union.duplicate_action_counts()) if config.merge_duplicate_actions else None
    base_at_steps = 0.0 if base is None else base[s_idx, a_idx]  # log-prob of the merged choice
    adjoint = _use_adjoint(config.backend, config.causal) and reward_net is None
    fast = not adjoint and use_fast(union, "fast" if config.backend == "adjoint" else config.backend, config.causal)
    lay = _fast.layout(union) if fast else None
    alay = _adjoint.layout(union) if adjoint else None
    history: dict[str, list[float]] = {"gap": [], "log_likelihood": []}
    converged, it = False, 0
    expected = np.zeros_like(demo_features)
    for it in range(1, config.max_iter + 1):
        reward, torch_reward = _reward(union, w, reward_net, config.beta, base)
        if adjoint:  # E phi and the demonstration steps' log pi in one backward pass, no policy stored
            expected, logp = _adjoint.expected_features(
                alay, reward_as(union, reward), union.discount, union.horizon, union.features, start,
                queries=(t_idx, s_idx, a_idx),
            )
            step_logp = np.maximum(logp, np.log(1e-300)) - base_at_steps
        elif fast:  # as soft_policy + forward_visitation, reusing one policy buffer across iterations
            buf = _fast.workspace(lay, (union.horizon, union.n_actions, union.n_states), dtype)
            pol, _ = _fast.backward(lay, reward_as(union, reward), union.discount, union.horizon, out=buf)
            policy = pol.transpose(0, 2, 1)
            model_counts = _fast.forward(lay, pol, start, per_action=True).T
        else:
            policy, _ = soft_policy(union, reward, causal=config.causal, dtype=dtype, backend="exact")
            model_counts = forward_visitation(union, policy, start, backend="exact")
        if not adjoint:
            expected = feature_counts(union, model_counts)
            probs = policy[t_idx, s_idx, a_idx]  # float32 policies: 1e-300 would round to 0, use the dtype's tiny
            step_logp = np.log(np.maximum(probs, max(1e-300, float(np.finfo(probs.dtype).tiny)))) - base_at_steps
        gap = demo_features - expected
        history["gap"].append(float(np.max(np.abs(gap))))
        history["log_likelihood"].append(float(step_logp.sum() / n_paths.sum()))
        if history["gap"][-1] < config.tol:
            converged = True
            break
        if reward_net is None:
            grad = -config.beta * gap - config.l2 * w  # eq. 13.13, ascent direction (plus ridge)
            if config.optimizer == "sgd":
                w = w + config.learning_rate * grad
            else:  # Adam on the ascent direction
                m1 = 0.9 * m1 + 0.1 * grad
                m2 = 0.999 * m2 + 0.001 * grad**2
                w = w + config.learning_rate * (m1 / (1 - 0.9**it)) / (np.sqrt(m2 / (1 - 0.999**it)) + 1e-8)
        else:
            import torch  # lazy: heavy dependency, imported where used

            # d(-log-lik)/d r(s[,a]) = D_model - D_demo; backprop through r = beta f(phi)
            per_state = model_counts - demo_counts
            if union.features.ndim == 2:
                per_state = per_state.sum(axis=1)
            weight = torch.as_tensor(per_state, dtype=torch_reward.dtype, device=torch_reward.device)
            optim.zero_grad()
            (config.beta * (weight * torch_reward).sum()).backward()
            optim.step()
    return MaxEntResult(
        cost_weights=w, reward_net=reward_net, feature_names=union.feature_names, beta=config.beta,
        converged=converged, n_iter=it, demo_features=demo_features, expected_features=expected,
        history=history,
    )
