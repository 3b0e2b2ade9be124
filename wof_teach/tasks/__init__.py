"""One-shot meshing tasks behind one protocol (SphereTask): look a task up by its command name.

Chapters "One-shot pericardium" and "One-shot LV and myocardium"."""

from .base import MaskRays, SphereTask
from .lv_myo import LVMyoTask
from .pericardium import PericardiumTask, RadiusTask

TASKS: dict[str, SphereTask] = {t.name: t for t in (PericardiumTask(), LVMyoTask())}


def get_task(name: str) -> SphereTask:
    """The task called `name` ("pericardium" or "lv-myo"), or a ValueError listing the choices."""
    if name not in TASKS:
        raise ValueError(f"task {name!r}: expected one of {sorted(TASKS)}")
    return TASKS[name]


__all__ = ["LVMyoTask", "MaskRays", "PericardiumTask", "RadiusTask", "SphereTask", "TASKS", "get_task"]
