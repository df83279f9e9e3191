"""GIFT SmolVLA uses SmolVLA's own processors unchanged (the goal image needs no processing step)."""

from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors


def make_gift_smolvla_pre_post_processors(config, dataset_stats=None):
    return make_smolvla_pre_post_processors(config, dataset_stats=dataset_stats)
