"""The compiled source is also plain Python: the law tests pass with NUMBA_DISABLE_JIT=1, and a
closed loop run as plain Python equals the compiled one."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from arms.scenario import load_scenario
from arms.simulate import simulate

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
PLAIN = {**os.environ, "NUMBA_DISABLE_JIT": "1"}


def test_law_tests_pass_as_plain_python():
    files = ["test_controller.py", "test_hysteresis.py", "test_rbf_observer.py", "test_plants.py"]
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "-k",
            "not renders",
            *(str(TESTS / f) for f in files),
        ],
        cwd=ROOT,
        env=PLAIN,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert " passed" in r.stdout and "failed" not in r.stdout


_RUN = """
import sys, json, numpy as np
from arms.core.jit import JIT_DISABLED
from arms.scenario import load_scenario
from arms.simulate import simulate
assert JIT_DISABLED
res = simulate(load_scenario(sys.argv[1], sys.argv[3:]), sys.argv[2], progress=False)
np.savez(sys.argv[2] + ".npz", **res.signals)
print(json.dumps({"backend": res.metrics["backend"], "message": res.message}))
"""

CASES = [
    ("example1", "analytic", []),
    ("example2", "analytic", ["controller.inverse=euler"]),
    ("example2", "mujoco", ["reality.hysteresis_mismatch=true", "reality.plant_hysteresis.rho2=1.3"]),
    ("example2", "mujoco", ["reality.sensor_noise_std=0.001", "controller.discretization=euler"]),
]


@pytest.mark.parametrize("scenario, plant, sets", CASES)
def test_plain_python_loop_equals_compiled(scenario, plant, sets, tmp_path):
    sets = [*sets, "simulation.duration=0.3"]
    r = subprocess.run(
        [sys.executable, "-c", _RUN, scenario, plant, *sets],
        cwd=tmp_path,
        env=PLAIN,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads(r.stdout.strip().splitlines()[-1])
    plain = np.load(tmp_path / f"{plant}.npz")
    res = simulate(load_scenario(scenario, sets), plant, progress=False)
    assert info["message"] == res.message
    assert res.metrics["backend"] == "compiled"  # the plain run is "stepwise" for MuJoCo, "compiled" else
    for name, x in res.signals.items():
        y = plain[name]
        assert x.shape == y.shape, name
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= 1e-12 * scale, name
