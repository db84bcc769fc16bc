"""The ``[mujoco]`` section: how the physics engine realises (49) (a section that loads without MuJoCo)."""

from __future__ import annotations

from typing import Annotated, Literal

from arms.core.section import Section, doc

__all__ = ["MujocoOptions"]


class MujocoOptions(Section, frozen=True):
    """``[mujoco]``: how the physics engine realises (49)."""

    angle_disturbance: Annotated[
        Literal["equivalent_torque", "none"], doc("how the cos term of (49) enters the rigid body")
    ] = "equivalent_torque"
    contacts: Annotated[bool, doc("collision detection (the arms cannot touch anything; off saves ~1/3)")] = False
    integrator: Annotated[Literal["RK4", "Euler", "implicitfast", "implicit"], doc("MuJoCo integrator")] = "RK4"
    timers: Annotated[
        bool,
        doc(
            "MuJoCo's profiling timers (mjData.timer) during the run; off, the engine's clock reads"
            " (~10 % of a step here) are skipped (the testbed does not read them)"
        ),
    ] = False
