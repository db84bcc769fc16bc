"""Plants: the registry of plant models, the analytic ODE models of the paper and the MuJoCo arms.

A new plant model is one module and one line here (or an entry point in the group
``arms.plants``, or a dotted path ``package.module:MODEL`` in ``plant.model``); see
docs/extending.md.  The MuJoCo plants (:mod:`arms.plants.mujoco`, :mod:`arms.plants.mujoco_arms`)
are imported only when a run asks for one (:mod:`arms.core.lazy`).
"""

from arms.core.contracts import ANALYTIC, ENGINE, CompiledPlant, Plant, PlantModel, check_plant_model
from arms.core.registry import Registry

from .analytic import (
    COOP_NN_EXAMPLE1_GAINS,
    COOP_NN_EXAMPLE2_GAINS,
    COOP_OBSERVER_EXAMPLE1_GAINS,
    COOP_OBSERVER_EXAMPLE2_GAINS,
    PAPER_EXAMPLE1_GAINS,
    PAPER_EXAMPLE2_GAINS,
    AnalyticPlant,
    RobotArm,
    make_numerical_mas,
    make_robot_arm,
    numerical_mas_rhs,
    rk4,
    robot_arm_rhs,
)

__all__ = [
    "PLANTS",
    "PlantModel",
    "Plant",
    "CompiledPlant",
    "AnalyticPlant",
    "ANALYTIC",
    "ENGINE",
    "numerical_mas_rhs",
    "robot_arm_rhs",
    "rk4",
]

# where the baselines' default gains (controller_defaults below) were tuned: `arms tune --topology random:30
# --train-seeds 0:12` for both models (arms/plants/analytic.py). A table that scores them on random:30 graphs
# takes other seeds (tests/test_seed_roles.py).
BASELINES_TUNED_ON = {"topology": 30, "seeds": range(0, 12)}

PLANTS: Registry[PlantModel] = Registry("plant model", "arms.plants", check=check_plant_model)
PLANTS.register(
    "numerical_mas",
    PlantModel(
        name="numerical_mas",
        order=3,
        make=make_numerical_mas,
        kinds=("analytic",),
        controller_defaults={
            "paper": PAPER_EXAMPLE1_GAINS,
            "coop-observer": COOP_OBSERVER_EXAMPLE1_GAINS,
            "coop-nn": COOP_NN_EXAMPLE1_GAINS,
        },
        validate_defaults={
            "max_rms_tracking_error_settled": 0.08,
            "max_abs_tracking_error_settled": 0.5,
            "max_abs_state": 1000.0,  # x_{i,3} swings to ~730 in the transient (u_d chatters, eps = 0.001)
        },
        doc="(48): Example 1, third-order numerical MAS",
    ),
    builtin=True,
)
PLANTS.register(
    "robot_arm",
    PlantModel(
        name="robot_arm",
        order=2,
        make=make_robot_arm,
        kinds=("mujoco", "analytic"),
        section="arm",
        params=RobotArm,
        output_unit="rad",
        input_name="torque",
        input_unit="N·m",
        controller_defaults={
            "paper": PAPER_EXAMPLE2_GAINS,
            "coop-observer": COOP_OBSERVER_EXAMPLE2_GAINS,
            "coop-nn": COOP_NN_EXAMPLE2_GAINS,
        },
        validate_defaults={"max_rms_tracking_error_settled": 0.03, "max_abs_tracking_error_settled": 0.1},
        has_arms=True,
        doc="(49): Example 2, single-link robot arm (MuJoCo or its ODE twin)",
    ),
    builtin=True,
)
