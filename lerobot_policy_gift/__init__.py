"""GIFT as a LeRobot policy plugin: `--policy.type=gift_smolvla` in lerobot's own tools.

lerobot's `register_third_party_plugins()` imports every installed distribution named `lerobot_policy_*`
(`make setup` installs this folder with `pip install -e --no-deps`); importing it registers the config.
The modules follow lerobot's naming: configuration_<type>, modeling_<type>, processor_<type>.
"""

from lerobot_policy_gift.configuration_gift_smolvla import GiftSmolVLAConfig

__all__ = ["GiftSmolVLAConfig"]
