"""What the pretraining families hold out: the evaluation tasks' target colours and object types.

The four evaluation tasks (and the appendix's sorting task) use, in the simulation suite:

| task    | manipulated object                      | target                                   |
|---------|-----------------------------------------|------------------------------------------|
| block   | a cube (blue/yellow/orange/cyan/red)    | the **purple** region (2 coloured distractors) |
| ball    | a **tennis ball** (sphere)              | an open **cardboard** box                |
| brush   | a **brush** pushing **trash**           | a **navy** dustpan                       |
| clothes | a **cloth** (flex), folded in half      | its own far edge                         |
| sorting | pink/blue cubes, white **trash**        | **green** / **red** papers               |

Rules enforced on every family layout (:func:`violations`) and on every generated corpus
(:func:`tracegen.sim.corpus.checks.check_corpus`):

1. No target (region, container, stack base, stain, bowl, drawer) has a held-out target colour
   (purple, cardboard, navy, red, green) or a colour within :data:`MIN_RGB_DISTANCE` of one.
2. No object of a held-out type (ball/sphere, brush, dustpan, trash, cloth) appears.
3. No evaluation task name appears as a pretraining task.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tracegen.sim.colors import COLORS

EVALUATION_TASKS = ("block", "ball", "brush", "clothes", "sorting")
HELD_OUT_TARGET_COLORS = ("purple", "cardboard", "navy", "red", "green")
HELD_OUT_OBJECT_TYPES = ("ball", "sphere", "brush", "dustpan", "trash", "cloth")
MIN_RGB_DISTANCE = 0.2


def held_out_rgb() -> dict[str, tuple[float, float, float]]:
    """Name -> RGB of the held-out target colours (from the simulation suite's palette)."""
    return {name: COLORS[name] for name in HELD_OUT_TARGET_COLORS}


def rgb_too_close(rgb) -> str:
    """The held-out colour within :data:`MIN_RGB_DISTANCE` of ``rgb`` (RGB in [0, 1]), or ''."""
    for name, ref in held_out_rgb().items():
        if float(np.linalg.norm(np.asarray(rgb, float) - np.asarray(ref, float))) < MIN_RGB_DISTANCE:
            return name
    return ""


def violations(task_name: str, layout: dict[str, Any]) -> list[str]:
    """Why a pretraining episode's layout breaks the hold-out rules (empty list: it does not).

    ``layout["objects"]`` lists ``{"role": "object"|"target", "type": str, "color": str, "rgb": [r, g, b]}``.
    """
    out = []
    if task_name in EVALUATION_TASKS:
        out.append(f"task {task_name!r} is an evaluation task")
    items = layout.get("objects")
    if not isinstance(items, list) or not items:
        return [*out, "layout has no 'objects' summary to check"]
    for item in items:
        kind, color, role = str(item.get("type", "")), str(item.get("color", "")), item.get("role")
        if kind in HELD_OUT_OBJECT_TYPES:
            out.append(f"{role} type {kind!r} is held out")
        if role == "target":
            if color in HELD_OUT_TARGET_COLORS:
                out.append(f"target colour {color!r} is held out")
            near = rgb_too_close(item.get("rgb", (-9.0, -9.0, -9.0)))
            if near:
                out.append(f"target colour {color!r} is too close to held-out {near!r}")
    return out
