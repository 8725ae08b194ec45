"""Rewards declared in YAML (rulespecs/rewards.yaml), compiled into TRL reward functions."""

from toolkit.rewards.compile import RewardFunction, RewardSet, compile_rewards, completion_text
from toolkit.rewards.kinds import KINDS
from toolkit.rewards.spec import load_rewardspec
from toolkit.spec.rewards import ActionParser


def load_parser(path) -> ActionParser:
    """The action parser of a reward spec (shared by training, evaluation and the policies)."""
    return load_rewardspec(path).parser


__all__ = ["ActionParser", "KINDS", "RewardFunction", "RewardSet", "compile_rewards", "completion_text",
           "load_parser", "load_rewardspec"]
