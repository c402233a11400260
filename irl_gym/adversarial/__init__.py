"""Adversarial imitation and inverse RL: GAIL (Ho & Ermon 2016, "Generative Adversarial Imitation Learning") and
AIRL (Fu, Luo & Levine 2018, "Learning Robust Rewards with Adversarial Inverse Reinforcement Learning").

A discriminator learns to tell the expert's transitions from those of an SB3 generator (PPO for Discrete actions,
SAC for Box actions), and the generator is trained on the discriminator's reward. GAIL's result is the policy;
AIRL's is also a state-only reward ``g`` that a fresh agent can be trained on
(:func:`irl_gym.sb3.train_on_reward`).

    >>> from irl_gym import demos
    >>> from irl_gym.adversarial import AdversarialConfig, train_airl
    >>> from irl_gym.envspec import env_config_of
    >>> d = demos.load("runs/cartpole")                                   # doctest: +SKIP
    >>> result = train_airl(d, env_config_of(d), AdversarialConfig(steps=100_000))   # doctest: +SKIP
    >>> result.reward.save("runs/cartpole-airl.npz")                      # doctest: +SKIP
"""

from irl_gym.adversarial.networks import AIRLDiscriminator, GAILDiscriminator, RunningNorm, TransitionBatch
from irl_gym.adversarial.trainer import (
    ALGOS,
    PPO_DEFAULTS,
    REWARD_NORMALIZATIONS,
    SAC_DEFAULTS,
    AdversarialConfig,
    AdversarialResult,
    Discriminator,
    discriminator_reward_vec_env,
    policy_log_prob,
    train_airl,
    train_gail,
)

__all__ = [
    "ALGOS",
    "AIRLDiscriminator",
    "AdversarialConfig",
    "AdversarialResult",
    "Discriminator",
    "GAILDiscriminator",
    "PPO_DEFAULTS",
    "REWARD_NORMALIZATIONS",
    "RunningNorm",
    "SAC_DEFAULTS",
    "TransitionBatch",
    "discriminator_reward_vec_env",
    "policy_log_prob",
    "train_airl",
    "train_gail",
]
