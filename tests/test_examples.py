"""End to end through the command line: Example 1, Example 2 on both plants, compare, validate."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from arms.cli import main


def _finite_metrics(m):
    for k, v in m.items():
        if isinstance(v, float):
            assert math.isfinite(v), k


@pytest.fixture(scope="module")
def example1(tmp_path_factory):
    out = tmp_path_factory.mktemp("ex1")
    assert main(["run", "example1", "--out", str(out), "--no-progress", "--full-rate"]) == 0
    return out, json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def example2_compare(tmp_path_factory):
    out = tmp_path_factory.mktemp("ex2cmp")
    assert main(["compare", "example2", "--out", str(out), "--no-progress"]) == 0
    return out, json.loads((out / "comparison.json").read_text())


def test_example1_meets_the_tracking_bound(example1):
    out, m = example1
    assert m["scenario"] == "example1" and m["plant"] == "analytic"
    assert m["steps"] == 20000 and m["duration"] == 20.0 and m["n_agents"] == 12
    assert m["settle_window"] == [10.0, 20.0]
    assert m["success"] is True
    assert m["rms_tracking_error_settled"] <= 0.08
    assert m["hysteresis_inverse_max_error"] <= 1e-8
    _finite_metrics(m)
    sig = np.load(out / "signals.npz")
    for name in ("time", "y", "y0", "x", "xhat", "z", "u_d", "v", "u", "theta", "Delta1", "W_norm"):
        assert sig[name].shape[0] == 20000, name
        assert np.all(np.isfinite(sig[name])), name
    # the metric is what the signals say
    err = sig["y"] - sig["y0"][:, None]
    win = sig["time"] >= 10.0
    assert m["rms_tracking_error_settled"] == pytest.approx(np.sqrt((err[win] ** 2).mean(axis=0)).max(), rel=1e-12)
    assert m["hysteresis_inverse_max_error"] == pytest.approx(np.abs(sig["u"] - sig["u_d"]).max(), rel=1e-12)
    for fig in ("outputs.png", "observer_errors.png", "controls.png"):
        assert (out / fig).stat().st_size > 10_000


def test_default_storage_is_100_hz_float32_and_the_metrics_stay_full_rate(tmp_path):
    # the same run stored at full rate and by default: the metrics are the same numbers (they
    # are taken in the loop), the stored rows are every 10th sample, rounded to float32
    import arms

    full = arms.run("example2", "analytic", duration=2.0, simulation__store_every=1, simulation__store_dtype="float64")
    slim = arms.run("example2", "analytic", duration=2.0)
    assert slim.metrics["store_every"] == 10 and full.metrics["store_every"] == 1
    for key in ("rms_tracking_error_settled", "max_abs_state", "control_total_variation_per_s", "max_W_norm"):
        assert slim.metrics[key] == full.metrics[key], key
    assert slim["time"].dtype == np.float64 and slim["y"].dtype == np.float32
    assert slim["y"].shape == (200, 12)
    np.testing.assert_array_equal(slim["time"], full["time"][::10])
    np.testing.assert_array_equal(slim["y"], full["y"][::10].astype(np.float32))
    np.testing.assert_array_equal(slim["W_norm"], full["W_norm"][::10].astype(np.float32))


def test_example2_on_both_plants_and_their_difference(example2_compare):
    out, c = example2_compare
    for kind in ("analytic", "mujoco"):
        m = c[kind]
        assert m["plant"] == kind and m["success"] is True
        assert m["rms_tracking_error_settled"] <= 0.03
        assert m["hysteresis_inverse_max_error"] <= 1e-8
        assert m["engine_warnings"] == {}
        _finite_metrics(m)
    assert c["max_abs_output_difference"] <= 1e-3
    a = np.load(out / "analytic" / "signals.npz")
    b = np.load(out / "mujoco" / "signals.npz")
    # the stored rows (every 10th, float32) are a subset of what the loop compared
    assert c["compared_samples"] == 20000
    assert np.abs(a["y"] - b["y"]).max() <= c["max_abs_output_difference"] + 1e-6
    assert (out / "comparison.png").stat().st_size > 10_000


def test_compare_takes_its_differences_at_every_sample():
    import arms

    c = arms.compare("example2", duration=1.0, simulation__store_every=1, simulation__store_dtype="float64")
    a, b = c["analytic"], c["mujoco"]
    assert c["compared_samples"] == 1000 == a["y"].shape[0]
    assert c["max_abs_output_difference"] == np.abs(a["y"] - b["y"]).max()
    assert c["max_abs_control_difference"] == np.abs(a["u_d"] - b["u_d"]).max()


def test_validate_passes_on_default_and_names_a_failing_row(capsys, tmp_path):
    assert main(["validate", "example2", "--no-progress", "--out", str(tmp_path / "a")]) == 0
    text = capsys.readouterr().out
    assert "all criteria hold" in text and "FAIL" not in text
    assert (
        main(
            [
                "validate",
                "example2",
                "--duration",
                "4",
                "--no-progress",
                "--out",
                str(tmp_path / "b"),
                "--set",
                "validate.max_rms_tracking_error_settled=1e-6",
            ]
        )
        == 1
    )
    text = capsys.readouterr().out
    failing = [line for line in text.splitlines() if line.endswith("FAIL")]
    assert len(failing) == 1 and failing[0].startswith("RMS tracking error, settled")
    assert "FAILED: RMS tracking error, settled" in text


@pytest.mark.parametrize(
    "argv, words",
    [
        (["run", "example9"], ["unknown scenario 'example9'", "example1"]),
        (["run", "example1", "--set", "controller.rhoo=[1,2,3]"], ["unknown key 'controller.rhoo'", "controller.rho"]),
        (["run", "example1", "--set", "controller.eps=fast"], ["controller.eps", "expected float"]),
        (["run", "example1", "--set", "controller.rho=[1,2]"], ["controller.rho", "needs 3 entries"]),
        (["run", "example1", "--dt", "-0.1"], ["simulation.dt", "> 0"]),
        (["run", "example1", "--set", "hysteresis.chi=2.0"], ["beta > |chi|"]),
        (
            ["run", "example1", "--plant", "mujoco"],
            ["plant 'mujoco' is not available for plant.model = 'numerical_mas'"],
        ),
        (["run", "example1", "--set", "controller.l_gain=[-1,2,3]"], ["not Hurwitz", "eigenvalues"]),
    ],
)
def test_bad_input_exits_2_with_one_clear_line(argv, words, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    for w in words:
        assert w in err
    assert not (tmp_path / "o").exists()  # nothing ran


def test_console_script_and_default_output_folder(tmp_path):
    exe = [sys.executable, "-m", "arms.cli"]
    r = subprocess.run([*exe, "run", "example2", "--duration", "0.5"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    folder = r.stdout.strip().splitlines()[-1].removeprefix("outputs written to ").strip()
    assert folder.startswith("runs/example2-v1-mujoco-")
    assert (tmp_path / folder / "metrics.json").is_file()
    r = subprocess.run([*exe, "run", "nope"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_hysteresis_figures(tmp_path):
    assert main(["figures", "hysteresis", "--out", str(tmp_path)]) == 0
    for name in ("fig1_hysteresis.png", "fig2_inverse.png", "fig3_inverse_identity.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def _bucket_extremes(signals, buckets):
    """The envelopes of full-rate signals by numpy (the test's own reference): per bucket of equal
    spans of samples, the min and max of y, e, u, v, x_k − x̂_k per agent, and of y0 and the RMS of e."""
    K = signals["time"].size
    edges = np.linspace(0, K, min(buckets, K) + 1).astype(int)
    e = signals["y"] - signals["y0"][:, None]
    parts = {"y": signals["y"], "e": e, "u": signals["u"], "v": signals["v"]}
    for k in range(signals["x"].shape[2]):
        parts[f"obs{k + 1}"] = signals["x"][:, :, k] - signals["xhat"][:, :, k]
    parts["y0"] = signals["y0"][:, None]
    parts["rms_e"] = np.sqrt(np.mean(e**2, axis=1))[:, None]
    return {n: (np.minimum.reduceat(a, edges[:-1]), np.maximum.reduceat(a, edges[:-1])) for n, a in parts.items()}


def test_the_figures_envelopes_hold_every_extreme_of_the_loop():
    # drawn from the envelopes taken in the loop: each bucket's min and max over every sample, so a
    # control peak between two stored rows is drawn; equal to the buckets of the full-rate signals
    import arms

    full = arms.run("example2", "mujoco", duration=2.0, simulation__store_every=1, simulation__store_dtype="float64")
    slim = arms.run("example2", "mujoco", duration=2.0)
    ref = _bucket_extremes(full.signals, 750)
    for name in ("y", "e", "u", "v", "obs1", "obs2", "rms_e", "y0"):
        for a, b in zip(slim.envelopes.get(name), ref[name], strict=True):
            if name == "rms_e":  # summed in order over agents (numpy sums pairwise)
                np.testing.assert_allclose(a, b, rtol=1e-14, atol=0, err_msg=name)
            else:
                np.testing.assert_array_equal(a, b, err_msg=name)
    lo, hi = slim.envelopes.get("u")
    assert max(-lo.min(), hi.max()) == slim.metrics["max_abs_torque"] == np.abs(full["u"]).max()
    # after the first sample the stored rows (every 10th) miss peaks the envelopes keep
    late = slim.envelopes.time > 0.05
    assert max(-lo[late].min(), hi[late].max()) > np.abs(slim["u"][slim.time > 0.05]).max()


def test_the_envelopes_kernel_takes_chunks_across_bucket_edges_and_keeps_nan():
    """LoopEnvelopes chunk by chunk over a whole run: the buckets of numpy's reduceat on the full
    signals; a NaN in a bucket is that bucket's min and max (np.minimum's rule)."""
    import arms
    from arms.metrics import LoopEnvelopes

    full = arms.run("example2", "mujoco", duration=1.0, simulation__store_every=1, simulation__store_dtype="float64")
    sig = full.signals
    K = sig["time"].size
    env = LoopEnvelopes(K, 1e-3, "xhat", 2, buckets=64)
    for k0 in range(0, K, 137):  # chunks across bucket edges
        env.update(k0, {name: a[k0 : k0 + 137] for name, a in sig.items()})
    ref = _bucket_extremes(sig, 64)
    assert env.reached == 64
    assert list(env.lo) == ["y", "e", "u", "v", "obs1", "obs2", "y0", "rms_e"]
    for name, (lo, hi) in ref.items():
        rtol = 1e-14 if name == "rms_e" else 0.0
        np.testing.assert_allclose(env.get(name)[0], lo, rtol=rtol, atol=0, err_msg=name)
        np.testing.assert_allclose(env.get(name)[1], hi, rtol=rtol, atol=0, err_msg=name)
    bad = {name: a[:50].copy() for name, a in sig.items()}
    bad["u"][20, 3] = np.nan
    one = LoopEnvelopes(50, 1e-3, "xhat", 2, buckets=5)
    one.update(0, bad)
    assert np.isnan(one.get("u")[0][2, 3]) and np.isnan(one.get("u")[1][2, 3])
    assert not np.isnan(one.get("u")[0][1, 3]) and not np.isnan(one.get("u")[0][2, 2])


def test_the_metrics_kernel_is_numpy_on_the_chunks_of_a_run():
    """MetricsAccumulator chunk by chunk against the same statistics by numpy on the full signals:
    sums to rounding, counts and maxima exactly; a NaN anywhere makes the run not finite."""
    import arms
    from arms.metrics import MetricsAccumulator

    full = arms.run("example2", "mujoco", duration=12.0, simulation__store_every=1, simulation__store_dtype="float64")
    sig = {n: a for n, a in full.signals.items()}
    N = sig["y"].shape[1]
    t0, t1 = window = full.scenario.settle_window
    K = sig["time"].size
    acc = MetricsAccumulator(window, N, n_samples=K)
    for k0 in range(0, K, 1500):
        acc.update({name: a[k0 : k0 + 1500] for name, a in sig.items()})
    err = sig["y"] - sig["y0"][:, None]
    win = (sig["time"] >= t0) & (sig["time"] <= t1)
    assert acc.n_tot == K and acc.n_win == int(win.sum()) > 0
    np.testing.assert_allclose(acc.sq_tot, np.sum(err**2, axis=0), rtol=1e-12)
    np.testing.assert_allclose(acc.sq_win, np.sum(err[win] ** 2, axis=0), rtol=1e-12)
    np.testing.assert_allclose(acc.tv, np.sum(np.abs(np.diff(sig["u_d"], axis=0)), axis=0), rtol=1e-12)
    np.testing.assert_array_equal(acc.last_ud, sig["u_d"][-1])
    # the effort: Σ u_d² over the run, and the total variation over the pairs both in the settled window
    np.testing.assert_allclose(acc.ud2_tot, np.sum(sig["u_d"] ** 2, axis=0), rtol=1e-12)
    pairs = win[1:] & win[:-1]
    np.testing.assert_allclose(acc.tv_win, np.sum(np.abs(np.diff(sig["u_d"], axis=0))[pairs], axis=0), rtol=1e-12)
    assert acc.max_win == np.max(np.abs(err[win]))
    assert acc.obs_win == np.max(np.abs(sig["x"][win] - sig["xhat"][win])) > 0
    assert acc.max_ud == np.max(np.abs(sig["u_d"])) and acc.max_u == np.max(np.abs(sig["u"]))
    assert acc.max_inv == np.max(np.abs(sig["u"] - sig["u_d"])) and acc.max_x == np.max(np.abs(sig["x"]))
    assert acc.max_u_win == np.max(np.abs(sig["u"][win]))
    assert acc.max_applied_win == np.max(np.abs(sig["applied"][win]))
    assert acc.max_w == np.max(sig["W_norm"]) and acc.finite
    # per agent over the window, and over the buckets of a run stopped early (its second half)
    from arms.kernels import BUCKET

    np.testing.assert_array_equal(acc.max_agent[:, BUCKET.e], np.max(np.abs(err[win]), axis=0))
    np.testing.assert_array_equal(acc.max_agent[:, BUCKET.u], np.max(np.abs(sig["u"][win]), axis=0))
    np.testing.assert_array_equal(acc.max_agent[:, BUCKET.ud], np.max(np.abs(sig["u_d"]), axis=0))
    np.testing.assert_array_equal(
        acc.max_agent[:, BUCKET.obs], np.max(np.abs(sig["x"][win] - sig["xhat"][win]), axis=(0, 2))
    )
    tail = acc.tail(3001)
    k = tail["start_sample"]
    assert 3001 <= k < 3001 + K / acc.BUCKETS and tail["samples"] == K - k
    np.testing.assert_allclose(tail["rms"], np.sqrt(np.mean(err[k:] ** 2, axis=0)), rtol=1e-12)
    np.testing.assert_array_equal(tail["max"][:, BUCKET.e], np.max(np.abs(err[k:]), axis=0))
    np.testing.assert_array_equal(tail["max"][:, BUCKET.applied], np.max(np.abs(sig["applied"][k:]), axis=0))
    np.testing.assert_allclose(tail["tv"], np.sum(np.abs(np.diff(sig["u_d"][k:], axis=0)), axis=0), rtol=1e-10)
    for where in ("u", "W_norm"):  # a signal the kernel reads, and one it does not
        bad = {name: a[:200].copy() for name, a in sig.items()}
        bad[where][150, 1] = np.nan
        one = MetricsAccumulator(window, N)
        one.update({name: a[:100] for name, a in bad.items()})
        assert one.finite
        one.update({name: a[100:] for name, a in bad.items()})
        assert not one.finite, where
