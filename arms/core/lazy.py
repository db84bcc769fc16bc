"""The optional heavy dependencies: the only imports made inside functions, where they are used.

Every other import of the project sits at the top of its module.  A command imports only what it
needs: loading a scenario or running the analytic plant never imports MuJoCo, a run without a
recording never imports Rerun, a process that draws no figure never imports matplotlib.  The
modules below are therefore imported where they are used; ``tests/test_architecture.py`` checks
that no other import sits inside a function (and that the imports among the project's modules
form no circle).

:data:`THIRD_PARTY` are the heavy third-party packages (each import costs a tenth of a second or
more, or starts threads); :data:`PROJECT` are the project's modules that import one of them at
their top, and so are themselves imported where used.
"""

from __future__ import annotations

__all__ = ["THIRD_PARTY", "PROJECT", "allowed"]

THIRD_PARTY: dict[str, str] = {
    "mujoco": "the physics engine: the MuJoCo plant, its scene, the arms' geometry of a recording",
    "rerun": "Rerun's SDK: the recording and the viewer",
    "matplotlib": "the figures",
    "dask": "the campaign engine",
    "distributed": "the campaign engine (Dask's scheduler and workers)",
    "optuna": "arms tune",
    "pyarrow": "the campaign tables as Parquet",
    "scipy.stats": "bootstrap intervals of the campaign tables",
    "scipy.sparse.csgraph": "a recording's graph layout, made in the command: the output process never imports it",
    "scipy.integrate": "solve_ivp: the Bouc–Wen flow for exponents without a closed form, the benchmark's ODE",
    "playwright": "the web viewer's browser test",
    "zenoh": "arms deploy: the middleware between the plant process and the agent processes",
}

PROJECT: dict[str, str] = {
    "arms.scene": "mujoco",
    "arms.plants.mujoco": "mujoco",
    "arms.plants.mujoco_arms": "mujoco",
    "arms.recording": "rerun",
    "arms.figures": "matplotlib",
    "arms.hysteresis_figures": "matplotlib",
}


def allowed(module: str) -> bool:
    """Whether ``module`` may be imported inside a function (it or a parent package is listed)."""
    parts = module.split(".")
    return any(".".join(parts[:k]) in THIRD_PARTY or ".".join(parts[:k]) in PROJECT for k in range(1, len(parts) + 1))
