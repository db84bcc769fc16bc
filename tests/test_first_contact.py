"""What a new user meets first: the compilation said, run states told apart, the API for studies, and
the small things (a did-you-mean for a scenario, --plant in any case, --no-progress everywhere,
no log left behind by a killed command)."""

import io
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

import arms
from arms.cli import build_parser, main
from arms.processes import Child
from arms.progress import CompileNotice, progress_bar


def test_the_compile_notice_speaks_only_when_the_first_chunk_is_slow():
    out = io.StringIO()
    quick = CompileNotice(True, after=0.5, file=out)
    assert quick.done() is None and out.getvalue() == ""
    slow = CompileNotice(True, after=0.05, file=out)
    time.sleep(0.2)
    took = slow.done()
    lines = out.getvalue().splitlines()
    assert took is not None and took >= 0.2 and len(lines) == 2
    assert "compiling the closed loop" in lines[0] and lines[1].startswith("arms: compiled in")
    assert CompileNotice(False, after=0.0, file=out).done() is None and len(out.getvalue().splitlines()) == 2


def test_the_progress_bar_counts_its_rate_from_its_start():
    bar = progress_bar(1000, "x", initial=400, delay=0.0)
    time.sleep(0.05)
    bar.update(500)
    d = bar._bar.format_dict
    assert d["initial"] == 400 and d["n"] == 500
    bar.close()


_CACHE_OF = "import arms.core.jit as j, subprocess, sys; print(j.CACHE_DIR)"


def test_the_processes_a_command_starts_share_its_compilation_cache(tmp_path):
    """A child (a sweep worker, a deployed agent) and its own child use the cache folder of the process
    that started them: none nests a cache of its own inside it (and compiles every law again); a child
    given a NUMBA_CACHE_DIR of its own uses that one."""
    from arms.core.jit import CACHE_DIR

    child = f"subprocess.run([sys.executable, '-c', {_CACHE_OF!r}], capture_output=True, text=True).stdout"
    grand = f"{_CACHE_OF}; print({child})"
    r = subprocess.run([sys.executable, "-c", grand], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(CACHE_DIR), str(CACHE_DIR)]
    own = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "own")}
    r = subprocess.run([sys.executable, "-c", _CACHE_OF], capture_output=True, text=True, env=own, timeout=120)
    assert os.path.dirname(r.stdout.strip()) == str(tmp_path / "own" / "arms-testbed"), r.stderr


@pytest.mark.slow
def test_a_first_run_says_it_compiles(tmp_path):
    """With an empty compilation cache: the notice, then the bar (measured after it)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "arms.cli", "run", "example2", "--plant", "analytic", "--duration",
                        "3", "--no-rrd", "--out", str(tmp_path / "o")], env=env, capture_output=True, text=True,
                       timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "compiling the closed loop" in r.stderr and "compiled in" in r.stderr


def test_run_states_are_distinct_in_status_message_and_exit_code(tmp_path, capsys):
    ok = arms.run("example2", "analytic", duration=1.0)
    bad = arms.run("example2", "analytic", duration=4.0, controller__inverse="euler")
    assert (ok.status, ok.success, ok.message) == ("completed", True, "ok")
    assert bad.status == "diverged" and not bad.success and bad.message.startswith("diverged at t =")
    assert bad.metrics["status"] == "diverged" and bad.metrics["interruption"] is None
    # a diverged run's settled metrics are over the second half of what ran, and finite
    t0, t1 = bad.metrics["settle_window"]
    assert t1 == pytest.approx(bad.metrics["simulated_time"]) and t0 == pytest.approx(t1 / 2, abs=4.0 / 500 + 1e-9)
    assert np.isfinite(bad.metrics["rms_tracking_error_settled"]) and "second half" in bad.metrics["settle_note"]
    rc = main(["validate", "example2", "--plant", "analytic", "--duration", "4", "--set", "controller.inverse=euler",
               "--out", str(tmp_path / "v"), "--no-progress", "--no-rrd"])  # fmt: skip
    assert rc == 3  # diverged, not a failed criterion
    assert json.loads((tmp_path / "v" / "metrics.json").read_text())["status"] == "diverged"
    rc = main(["validate", "example2", "--plant", "analytic", "--duration", "1", "--set",
               "validate.max_rms_tracking_error_settled=1e-9", "--out", str(tmp_path / "f"), "--no-progress",
               "--no-rrd"])  # fmt: skip
    m = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert rc == 1 and m["status"] == "failed_validation" and not m["validation"]["criteria_met"]
    assert "RMS tracking error, settled [rad]" in m["validation"]["failed"]
    assert "FAILED: diverged" in capsys.readouterr().out


def test_per_agent_metrics_and_their_worst():
    res = arms.run("example2", "analytic", duration=2.0)
    per = res.metrics_per_agent
    assert set(per) == set(res.metrics["metrics_per_agent"]) and all(v.shape == (12,) for v in per.values())
    for name in ("rms_tracking_error_settled", "max_abs_tracking_error_settled", "max_observer_error_settled",
                 "max_abs_control", "max_abs_torque_settled", "max_abs_applied_torque_settled",
                 "control_total_variation_per_s", "rms_tracking_error_total", "control_energy",
                 "control_total_variation_settled_per_s"):  # fmt: skip
        assert per[name].max() == pytest.approx(res.metrics[name], rel=1e-12), name
    assert res.metrics["worst_agent"] == 1 + int(per["rms_tracking_error_settled"].argmax())
    e = res["y"].astype(float) - res["y0"].astype(float)[:, None]  # stored every 10th sample, float32
    rms = np.sqrt((e[res.time >= 1.0] ** 2).mean(axis=0))
    np.testing.assert_allclose(rms, per["rms_tracking_error_settled"], rtol=2e-2)
    full = arms.run("example2", "analytic", duration=2.0, simulation__store_every=1, simulation__store_dtype="float64")
    ud, t = full["u_d"], full.time
    np.testing.assert_allclose(full.metrics_per_agent["control_energy"], np.mean(ud**2, axis=0), rtol=1e-12)
    w = (t >= 1.0) & (t <= 2.0)
    tv = np.sum(np.abs(np.diff(ud, axis=0))[w[1:] & w[:-1]], axis=0) / (w.sum() * 1e-3)
    np.testing.assert_allclose(full.metrics_per_agent["control_total_variation_settled_per_s"], tv, rtol=1e-12)


def test_a_loaded_scenario_is_varied_and_the_repr_is_short():
    scn = arms.load("example2", duration=1.0)
    varied = scn.replace(controller__eps=0.05, controller__rho=np.array([10.0, 20.0]), seed=np.int64(3))
    assert varied.controller.eps == 0.05 and varied.controller.rho == [10.0, 20.0] and varied.simulation.seed == 3
    assert scn.controller.eps != 0.05 and arms.load(scn, "controller.eps=0.05").controller.eps == 0.05
    assert arms.load(scn) is scn
    res = arms.run(scn, plant="analytic", controller__eps=0.05)
    assert res.scenario.controller.eps == 0.05 and res.success
    assert len(repr(res)) < 200 and "completed" in repr(res) and len(repr(scn)) < 250
    with pytest.raises(arms.ScenarioError, match=r"did you mean 'simulation.duration'"):
        arms.load("example2", durration=3.0)
    with pytest.raises(arms.ScenarioError, match=r"controller.eps = -1.0"):
        scn.replace(controller__eps=-1.0)
    with pytest.raises(arms.ScenarioError, match=r"did you mean 'example2'"):
        arms.load("exmaple2")


def test_small_things(tmp_path, capsys):
    assert main(["run", "example2", "--plant", "Analytic", "--duration", "0.2", "--no-progress", "--no-rrd",
                 "--out", str(tmp_path / "a")]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["run", "example2", "--plant", "analytic", "--duration", "0.2", "--no-progress", "--no-rrd",
                 "--out", str(tmp_path / "a")]) == 0  # fmt: skip
    assert "holds an earlier run" in capsys.readouterr().err
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert any("--no-progress" in a.option_strings for a in p._actions), name


def test_a_killed_command_leaves_no_child_log(tmp_path):
    before = set(os.listdir(tmp_path))
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    code = (
        "from arms.processes import Child; import time; c = Child(['sleep', '30']); print(c.pid, flush=True); "
        "time.sleep(30)"
    )
    p = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
    child = int(p.stdout.readline())
    p.kill()
    p.wait(timeout=10)
    os.kill(child, 9)
    assert not [n for n in set(os.listdir(tmp_path)) - before if n.startswith("arms-child-")]
    c = Child([sys.executable, "-c", "print('hello'); import sys; print('boom', file=sys.stderr)"])
    c.wait(timeout=30)
    assert "hello" in c.output() and "boom" in c.output() and c.reason() == "boom"
    c.stop()


def test_a_sweep_says_completed_and_criteria_met_per_grid_point(tmp_path, capsys):
    """'succeeded' is 'did not diverge'; criteria_met is arms validate's verdict; one line per grid point."""
    rc = main(["sweep", "example2", "--seeds", "0:2", "--plant", "analytic", "--serial", "--no-progress",
               "--set", "simulation.duration=1.0", "--set", "validate.max_abs_tracking_error_settled=10.0",
               "--grid", "validate.max_rms_tracking_error_settled=[1e-9, 10.0]",
               "--out", str(tmp_path / "s")])  # fmt: skip
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert rc == 0 and summary["succeeded"] == 4
    # every case completes; the criteria hold under the loose limit only
    assert summary["criteria_met"] == 2 and sorted(g["criteria_met"] for g in summary["groups"]) == [0, 2]
    assert "4 completed without diverging (2 of them met the scenario's validation criteria)" in out
    lines = [ln for ln in out.splitlines() if "validate.max_rms_tracking_error_settled=" in ln]
    assert len(lines) == 2 and all("median" in ln for ln in lines)
    assert sorted(ln.rsplit(";", 1)[1].strip() for ln in lines) == [
        "0 of 2 met the criteria",
        "2 of 2 met the criteria",
    ]
    import csv

    with open(tmp_path / "s" / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["criteria_met"] for r in rows) == ["False", "False", "True", "True"]
    assert {r["success"] for r in rows} == {"True"}
