"""MAPF instances: the `Instance` type, MovingAI and PRIMAL/PICO file formats, random generation
and the shipped benchmark sets (Paper III-A, IV-A). See ``docs/instances.md``."""

from cramp.instances.benchmarks import (
    POGEMA_AGENT_COUNTS,
    benchmark_dir,
    load_pico_index,
    load_pico_set,
    load_pogema_random,
    pico_set_path,
)
from cramp.instances.errors import InstanceError, MapFormatError
from cramp.instances.generate import random_instance
from cramp.instances.instance import Instance

__all__ = [
    "POGEMA_AGENT_COUNTS",
    "Instance",
    "InstanceError",
    "MapFormatError",
    "benchmark_dir",
    "load_pico_index",
    "load_pico_set",
    "load_pogema_random",
    "pico_set_path",
    "random_instance",
]
