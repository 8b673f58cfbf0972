"""The corpus's embodiments: how to build each one, which env drives it, and where it can work.

An :class:`Embodiment` draws a per-episode :class:`~tracegen.robots.base.RobotBuilder` (skin tone
of the hand, active arm of the pair), the matching :class:`~tracegen.sim.families.base.Reach`, the
env class (:class:`~tracegen.sim.env.SimEnv` or the hand's mocap :class:`HandEnv`) and the body an
egocentric camera's gaze follows. The scene always names the robot's elements with the prefix ``fr3/``
(``tracegen.sim.scene.ROBOT_PREFIX``), whatever the embodiment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tracegen.errors import InputError
from tracegen.sim.families.base import Reach

PREFIX = "fr3/"


@dataclass(frozen=True)
class EmbodimentDraw:
    """One episode's embodiment: builder, env class, reach, followed body, and a label for the summary."""

    name: str
    builder: object
    env_class: type
    reach: Reach
    follow_body: str
    variant: str = ""


@dataclass(frozen=True)
class Embodiment:
    """A named embodiment; ``draw(rng)`` gives the per-episode :class:`EmbodimentDraw`."""

    name: str
    draw: Callable[[np.random.Generator], EmbodimentDraw]
    human: bool = False


def _fr3(rng: np.random.Generator) -> EmbodimentDraw:
    from tracegen.robots.fr3 import FR3Builder
    from tracegen.sim.env import SimEnv

    return EmbodimentDraw("fr3", FR3Builder(), SimEnv, Reach(pour_toward_base=False), f"{PREFIX}hand")


def _ur5e(rng: np.random.Generator) -> EmbodimentDraw:
    from tracegen.robots.ur5e import UR5eBuilder
    from tracegen.sim.env import SimEnv

    return EmbodimentDraw(
        "ur5e", UR5eBuilder(), SimEnv, Reach(x=(0.38, 0.62), y=(-0.25, 0.25)), f"{PREFIX}hand"
    )


def _small_arm(rng: np.random.Generator) -> EmbodimentDraw:
    from tracegen.robots.small_arm import SMALL_ARM_MOUNT_X, SMALL_ARM_WORKSPACE, SmallArmBuilder
    from tracegen.sim.env import SimEnv

    x, y = SMALL_ARM_WORKSPACE
    reach = Reach(x=x, y=y, max_z=0.22, pusher_half=0.01, base_xy=(SMALL_ARM_MOUNT_X, 0.0))
    return EmbodimentDraw("small_arm", SmallArmBuilder(), SimEnv, reach, f"{PREFIX}hand")


def _bimanual(rng: np.random.Generator) -> EmbodimentDraw:
    from tracegen.robots.bimanual import PAIR_HALF_SPACING, SIDES, BimanualBuilder, pair_workspace
    from tracegen.sim.env import SimEnv

    side = SIDES[int(rng.integers(2))]
    x, y = pair_workspace(side)
    sign = 1.0 if side == "left" else -1.0
    reach = Reach(x=x, y=y, max_z=0.2, base_xy=(0.0, sign * PAIR_HALF_SPACING))
    return EmbodimentDraw("bimanual", BimanualBuilder(side), SimEnv, reach, f"{PREFIX}{side}/hand", side)


def _hand(rng: np.random.Generator) -> EmbodimentDraw:
    from tracegen.robots.hand import HandBuilder, HandLook
    from tracegen.sim.hand_env import HandEnv

    builder = HandBuilder.sample(rng)
    look: HandLook = builder.look
    reach = Reach(push_dz=-look.tcp_below_palm, pusher_half=look.palm_half[0])
    return EmbodimentDraw("hand", builder, HandEnv, reach, f"{PREFIX}palm")


EMBODIMENTS: dict[str, Embodiment] = {
    "fr3": Embodiment("fr3", _fr3),
    "ur5e": Embodiment("ur5e", _ur5e),
    "small_arm": Embodiment("small_arm", _small_arm),
    "bimanual": Embodiment("bimanual", _bimanual),
    "hand": Embodiment("hand", _hand, human=True),
}


def embodiment(name: str) -> Embodiment:
    if name not in EMBODIMENTS:
        raise InputError(f"embodiment {name!r}: unknown (known: {', '.join(EMBODIMENTS)})")
    return EMBODIMENTS[name]
