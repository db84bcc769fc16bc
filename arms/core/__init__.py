"""The infrastructure every other layer builds on; nothing here knows the paper.

- :mod:`arms.core.jit`: how laws are compiled (numba, cached; plain Python with
  ``NUMBA_DISABLE_JIT=1``), entry points and the one helper that gives their compiled form.
- :mod:`arms.core.layout`: the named layouts of the flat arrays the compiled loop takes.
- :mod:`arms.core.abi`: the signatures of the entry points, failure codes, the leader's message.
- :mod:`arms.core.contracts`: what a controller kind, a network model and a plant model are.
- :mod:`arms.core.registry`: names -> plug-ins.
- :mod:`arms.core.section`: the typed, frozen configuration sections.
- :mod:`arms.core.errors`: the scenario error.
- :mod:`arms.core.lazy`: the optional heavy dependencies, the only modules imported where used.

The layers above it: ``controllers/`` (the paper's mathematics and the controllers), then
``arms/plants``, ``arms/network`` (plants and network models), ``arms/scenario.py``, the loop and
the run (``arms/loop.py``, ``arms/simulate.py``), its outputs, campaigns and the command line.
"""
