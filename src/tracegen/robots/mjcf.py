"""A robot from a user-supplied MJCF or URDF file (e.g. the real FR3 meshes), attached into the scene.

The file's element names are given by :class:`MjcfRobotNames` (defaults match MuJoCo Menagerie's
``franka_fr3``: ``joint1..7``, ``actuator1..7``, site ``attachment_site``). Missing pieces are added, so
a bare URDF works: position servos on arm joints that have no actuator (gain ``servo_kp``, gravity
compensation on every body), and the TCP site on ``hand_body`` at ``tcp_offset`` when the file has no
such site. ``replace_actuators=True`` swaps the file's arm actuators for position servos (needed for
Menagerie's ``franka_fr3``, whose actuators are torque motors). Without a gripper the grasp assist
still works from the TCP site.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tracegen.errors import InputError
from tracegen.geometry import yaw_quat
from tracegen.robots.base import RobotBuilder, RobotSpec
from tracegen.robots.fr3 import FR3_HOME_Q, FR3_Q_MAX, FR3_Q_MIN


@dataclass(frozen=True)
class MjcfRobotNames:
    """Element names inside the user's file (before prefixing)."""

    base_body: str = "base"
    arm_joints: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
    arm_actuators: tuple[str, ...] = tuple(f"actuator{i}" for i in range(1, 8))
    finger_joints: tuple[str, ...] = ()
    gripper_actuators: tuple[str, ...] = ()
    tcp_site: str = "attachment_site"
    flange_site: str = ""
    hand_body: str = ""
    home_q: tuple[float, ...] = FR3_HOME_Q
    q_min: tuple[float, ...] = FR3_Q_MIN
    q_max: tuple[float, ...] = FR3_Q_MAX
    gripper_open: float = 0.04
    gripper_closed: float = 0.0
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    servo_kp: float = 2000.0
    servo_damping: float = 100.0
    replace_actuators: bool = False


class MjcfRobotBuilder(RobotBuilder):
    """Attach the robot in ``path`` (.xml MJCF or .urdf) at the base pose, under the name prefix."""

    name = "mjcf"

    def __init__(self, path: str | Path, names: MjcfRobotNames | None = None, name: str = "fr3") -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: robot model file not found")
        if self.path.suffix.lower() not in (".xml", ".mjcf", ".urdf"):
            raise InputError(f"{self.path}: expected an MJCF (.xml) or URDF (.urdf) file")
        self.names = names or MjcfRobotNames()
        self.name = name

    def build(self, spec, prefix: str = "fr3/", base_pos=(0.0, 0.0, 0.0), base_yaw: float = 0.0) -> RobotSpec:
        import mujoco

        try:
            child = mujoco.MjSpec.from_file(str(self.path))
        except ValueError as err:
            raise InputError(f"{self.path}: MuJoCo cannot load this model ({err})") from None
        frame = spec.worldbody.add_frame(pos=list(base_pos), quat=yaw_quat(base_yaw))
        n = self.names
        self._complete(child)
        tcp_body = n.hand_body or child.site(n.tcp_site).parent.name
        spec.attach(child, prefix=prefix, frame=frame)

        def p(x: str) -> str:
            return f"{prefix}{x}" if x else ""

        return RobotSpec(
            name=self.name,
            base_body=p(n.base_body),
            arm_joints=tuple(p(j) for j in n.arm_joints),
            arm_actuators=tuple(p(a) for a in n.arm_actuators),
            finger_joints=tuple(p(j) for j in n.finger_joints),
            gripper_actuators=tuple(p(a) for a in n.gripper_actuators),
            tcp_site=p(n.tcp_site),
            flange_site=p(n.flange_site),
            hand_body=p(tcp_body),
            home_q=n.home_q,
            q_min=n.q_min,
            q_max=n.q_max,
            gripper_open=n.gripper_open,
            gripper_closed=n.gripper_closed,
        )

    def _complete(self, child) -> None:
        """Add the TCP site and arm servos the file lacks (see the module docstring)."""
        import mujoco

        n = self.names
        if child.site(n.tcp_site) is None:
            hand = child.body(n.hand_body) if n.hand_body else None
            if hand is None:
                raise InputError(
                    f"{self.path}: no site named {n.tcp_site!r} "
                    "(set MjcfRobotNames.tcp_site, or hand_body and tcp_offset to add one)"
                )
            hand.add_site(name=n.tcp_site, pos=list(n.tcp_offset), size=[0.005, 0, 0], group=4)
        added = False
        for joint, actuator in zip(n.arm_joints, n.arm_actuators, strict=True):
            if child.joint(joint) is None:
                raise InputError(f"{self.path}: no joint named {joint!r} (set MjcfRobotNames.arm_joints)")
            existing = child.actuator(actuator)
            if existing is not None and n.replace_actuators:
                child.delete(existing)
                existing = None
            elif existing is not None and existing.biastype != mujoco.mjtBias.mjBIAS_AFFINE:
                raise InputError(
                    f"{self.path}: actuator {actuator!r} is not a position servo "
                    "(set MjcfRobotNames.replace_actuators=True)"
                )
            if existing is None:
                act = child.add_actuator(name=actuator, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
                act.set_to_position(kp=n.servo_kp)
                child.joint(joint).damping = [n.servo_damping, 0.0, 0.0]
                added = True
        if added:
            for body in child.bodies:
                if body.name != "world":
                    body.gravcomp = 1.0
