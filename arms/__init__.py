"""arms: a physics-engine testbed for distributed adaptive NN consensus tracking.

Layout: ``controllers/`` holds the paper's mathematics (hysteresis, graph, RBF
networks, observer, backstepping controller); ``arms/`` holds the testbed around
it (plants, scenarios, the closed loop, metrics, figures, recording, command line).
"""

__version__ = "0.1.0"
