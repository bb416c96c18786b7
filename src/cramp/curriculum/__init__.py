"""Boosted curriculum learning (Paper III-G): config and presets, the learner-side state
machine, and the worker-side `InstanceSampler`. Pure Python/numpy; see ``docs/curriculum.md``."""

from cramp.curriculum.config import (
    CURRICULUM_KINDS,
    POOR_RULES,
    PRESETS,
    CurriculumConfig,
    level_ranges,
)
from cramp.curriculum.sampler import CurriculumSampler, read_message, write_message
from cramp.curriculum.schedule import Curriculum, draw_params, grow_patience

__all__ = [
    "CURRICULUM_KINDS",
    "POOR_RULES",
    "PRESETS",
    "Curriculum",
    "CurriculumConfig",
    "CurriculumSampler",
    "draw_params",
    "grow_patience",
    "level_ranges",
    "read_message",
    "write_message",
]
