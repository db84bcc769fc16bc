"""The scheme of the paper as code: Bouc–Wen hysteresis and its inverse, the
communication graph, RBF networks, the observer and the distributed backstepping
controller.  Parameters are frozen dataclasses; state is explicit arrays over the
agent axis."""
