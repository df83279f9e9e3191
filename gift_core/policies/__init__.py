"""Backbone registry: a registered name -> (config dataclass, policy module), LeRobot style."""

from __future__ import annotations

import json
from pathlib import Path

from gift_core.policies.base import CONFIG_NAME, MiniVLA, PolicyConfig
from gift_core.policies.cogact import MiniCogACT
from gift_core.policies.openvla import MiniOpenVLA
from gift_core.policies.pi0 import MiniPi0

POLICIES: dict[str, type[MiniVLA]] = {cls.config_class.type: cls for cls in (MiniOpenVLA, MiniCogACT, MiniPi0)}


def policy_class(name: str) -> type[MiniVLA]:
    if name not in POLICIES:
        raise ValueError(f"unknown backbone {name!r}; registered: {sorted(POLICIES)}")
    return POLICIES[name]


def make_config(name: str, **fields) -> PolicyConfig:
    return policy_class(name).config_class(**fields)


def make_policy(name: str, **fields) -> MiniVLA:
    """A freshly initialised policy of a registered family; `fields` override its config defaults."""
    cls = policy_class(name)
    return cls(cls.config_class(**fields))


def load_policy(directory: str | Path) -> MiniVLA:
    """Load any registered policy saved with `save_pretrained` (the family is read from config.json);
    a lerobot checkpoint (smolvla, gift_smolvla) loads as a LeRobotVLA."""
    config_path = Path(directory) / CONFIG_NAME
    if not config_path.exists():
        raise FileNotFoundError(f"no policy at {directory} (missing {CONFIG_NAME})")
    from gift_core.policies.lerobot_family import LeRobotVLA, is_lerobot_checkpoint

    if is_lerobot_checkpoint(directory):
        return LeRobotVLA.from_pretrained(directory)
    return policy_class(json.loads(config_path.read_text())["type"]).from_pretrained(directory)


__all__ = ["POLICIES", "MiniVLA", "PolicyConfig", "load_policy", "make_config", "make_policy", "policy_class"]
