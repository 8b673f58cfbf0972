"""Pretraining task families beyond the evaluation tasks (see :mod:`.held_out` for what they never use).

``make_family(name, reach)`` builds one; ``FAMILIES`` lists the names.
"""

from __future__ import annotations

from tracegen.errors import InputError
from tracegen.sim.families.base import FamilyTask, Reach


def family_registry() -> dict[str, type[FamilyTask]]:
    """Name -> family class."""
    from tracegen.sim.families.drawer import DrawerTask
    from tracegen.sim.families.pick_place import PlaceInContainerTask, PlaceOnRegionTask, StackTask
    from tracegen.sim.families.pour import PourTask
    from tracegen.sim.families.push import PushTask
    from tracegen.sim.families.wipe import WipeTask

    return {
        "place_region": PlaceOnRegionTask,
        "place_container": PlaceInContainerTask,
        "push": PushTask,
        "stack": StackTask,
        "drawer": DrawerTask,
        "pour": PourTask,
        "wipe": WipeTask,
    }


FAMILIES = ("place_region", "place_container", "push", "stack", "drawer", "pour", "wipe")


def make_family(name: str, reach: Reach | None = None) -> FamilyTask:
    """A family task by name, with layouts inside ``reach``; raises InputError listing the names."""
    registry = family_registry()
    if name not in registry:
        raise InputError(f"family {name!r}: unknown (known: {', '.join(FAMILIES)})")
    return registry[name](reach)


__all__ = ["FAMILIES", "FamilyTask", "Reach", "family_registry", "make_family"]
