"""Task specs: TOML files (docs/spec.md) loaded into frozen, validated data."""

from nsverify.spec.load import load_task, loads_task
from nsverify.spec.model import BUILTIN_MODELS, Dynamics, GPConfig, Task, TrainingConfig

__all__ = ["BUILTIN_MODELS", "Dynamics", "GPConfig", "Task", "TrainingConfig", "load_task",
           "loads_task"]
