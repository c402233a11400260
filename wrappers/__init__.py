"""Gymnasium wrappers of irl-gym: record demonstrations, replace the reward with a learned one."""

from wrappers.learned_reward import ComputeFeatures, LearnedReward, LearnedRewardVectorEnv
from wrappers.record import RecordDemonstrations

__all__ = ["ComputeFeatures", "LearnedReward", "LearnedRewardVecEnv", "LearnedRewardVectorEnv", "RecordDemonstrations"]


def __getattr__(name):
    # Lazy: LearnedRewardVecEnv subclasses an SB3 class, and SB3 (with torch) is a heavy import that the plain
    # Gymnasium wrappers do not need.
    if name == "LearnedRewardVecEnv":
        from wrappers.sb3 import LearnedRewardVecEnv  # lazy: SB3 is heavy (see above)

        return LearnedRewardVecEnv
    raise AttributeError(f"module 'wrappers' has no attribute {name!r}")
