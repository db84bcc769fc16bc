"""The scheme of the paper as code: Bouc–Wen hysteresis and its inverse, the communication
graph, RBF networks, the observer and the distributed backstepping controller, and the
registry of controllers (``controller.kind``).

Parameters are frozen sections (:mod:`arms.core.section`); state is explicit flat arrays
over the agent axis, laid out by name (:mod:`arms.core.layout`); every law is written once and
runs compiled and as plain Python (:mod:`arms.core.jit`).  A new controller is one module and one
line below (or an entry point in the group ``arms.controllers``, or ``controller.kind =
"package.module:Kind"``); see docs/extending.md and the contract
:class:`arms.core.contracts.ControllerKind`.
"""

from arms.core.contracts import check_controller
from arms.core.registry import Registry

from .ablations import ABLATIONS, make
from .baselines import CoopNN, CoopObserver
from .paper import PaperController

__all__ = ["CONTROLLERS"]

CONTROLLERS: Registry = Registry("controller", "arms.controllers", check=check_controller)
CONTROLLERS.register("paper", PaperController(), builtin=True)
for _tag in ABLATIONS:
    CONTROLLERS.register(_tag, make(_tag), builtin=True)
CONTROLLERS.register("coop-observer", CoopObserver(), builtin=True)
CONTROLLERS.register("coop-nn", CoopNN(), builtin=True)
