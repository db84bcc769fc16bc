"""arms: a physics-engine testbed for distributed adaptive NN consensus tracking.

Layers: ``arms/core/`` is the infrastructure (compilation, named layouts of the loop's arrays,
entry-point signatures, plug-in contracts, registries, configuration sections); ``controllers/``
holds the paper's mathematics (hysteresis, graph, RBF networks, observer, the controllers and
their registry); ``arms/`` holds the testbed around it (plants, network models, scenarios, the
closed loop, metrics, figures, recording, campaigns, command line).  The Python API (docs/api.md)::

    import arms
    res = arms.run("example2", plant="analytic", duration=5)
    res.metrics["rms_tracking_error_settled"]
"""

import importlib

__version__ = "0.2.0"

__all__ = ["load", "run", "compare", "validate", "RunResult", "Failure", "Scenario", "ScenarioError", "__version__"]

_LAZY = {
    "load": ("api", "load"),
    "run": ("api", "run"),
    "compare": ("api", "compare"),
    "validate": ("api", "validate"),
    "RunResult": ("simulate", "RunResult"),
    "Failure": ("simulate", "Failure"),
    "Scenario": ("scenario", "Scenario"),
    "ScenarioError": ("core.errors", "ScenarioError"),
}


def __getattr__(name: str):  # imports on first use: `import arms` stays cheap
    if name in _LAZY:
        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(f"{__name__}.{mod}"), attr)
    raise AttributeError(f"module 'arms' has no attribute {name!r}")
