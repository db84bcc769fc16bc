"""The lag floor (arms/network/floor.py), the receiver-side predictor and the oracle under a network.

The floor is checked against truth: closed forms on a chain (each hop adds the delay), and a dense
solve of the ideal followers' equations at every sample of a run with jitter, loss, a slower
broadcast and quantization (messages of age zero make them simultaneous).  Then what the issue asks
of the scheme: on Fig. 4 the floor is the error at delays of 10 ms and more; the predictor cuts it;
the oracle and every controller kind track within their floor.
"""

import re
from pathlib import Path

import numpy as np
import pytest

import arms
from arms.campaigns.league import controller_table
from arms.scenario import build_scenario
from controllers import CONTROLLERS


def _chain(tmp_path, n=4):
    edges = ", ".join(f"[{i}, {i + 1}, 1.0]" for i in range(1, n))
    (tmp_path / "chain.toml").write_text(f"n_agents = {n}\npinning = {{ 1 = 2.0 }}\nedges = [{edges}]\n")
    return str(tmp_path / "chain.toml")


def test_the_floor_of_a_chain_is_each_hop_delayed(tmp_path):
    """Agent i of a chain hears agent i − 1 only (agent 1 the leader), each message d samples late: the
    ideal follower i is y0 delayed by i·d samples, so its floor is the RMS of y0(t − i·d·dt) − y0(t)."""
    d = 7
    res = arms.run("example2", "analytic", duration=6.0, graph__file=_chain(tmp_path), network__delay=d * 1e-3,
                   simulation__store_every=1, simulation__store_dtype="float64")  # fmt: skip
    t = res.time
    scn = res.scenario
    y0 = scn.leader_signal(t)[0]
    yf = res["y_floor"]
    for i in range(4):
        lag = (i + 1) * d
        expect = scn.leader_signal(np.maximum(t - lag * 1e-3, 0.0))[0]
        np.testing.assert_allclose(yf[lag:, i], expect[lag:], atol=1e-12)
    win = t >= 3.0
    per = np.sqrt(np.mean((yf[win] - y0[win, None]) ** 2, axis=0))
    net = res.metrics["network"]
    np.testing.assert_allclose(net["lag_floor_rms_per_agent"], per, rtol=1e-12)
    assert net["lag_floor_rms"] == pytest.approx(per.max(), rel=1e-12) and per.argmax() == 3
    assert net["excess_over_floor"] == pytest.approx(res.metrics["rms_tracking_error_settled"] - per.max())


def _reference(res) -> np.ndarray:
    """The ideal followers by a dense solve per sample, from the run's stored per-link ages and weights:
    the agents the leader reaches over the links up now solve y_i = Σ w ŷ / Σ w (and the same of the
    velocities); the others go on at their last velocity."""
    scn = res.scenario
    N, dt = scn.graph().n_agents, scn.simulation.dt
    links = res.metrics["network"]["links"]
    age, wgt, t = res["net_link_age"], res["net_link_weight"], res.time
    q = scn.network.quantization
    Q = (lambda v: q * np.floor(v / q + 0.5)) if q > 0 else (lambda v: v)
    yf, vf = np.zeros((t.size, N)), np.zeros((t.size, N))
    for k in range(t.size):
        if k == 0:
            y00, v00 = scn.leader_signal(np.zeros(1))
            yf[0], vf[0] = y00[0], v00[0]
            continue
        reach = np.zeros(N + 1, bool)
        reach[0] = True  # the leader; agent i is reach[i]
        for _ in range(N):
            for ln, (j, i) in enumerate(links):
                if wgt[k, ln] > 0 and reach[j]:
                    reach[i] = True
        A, c, cv, den = np.zeros((N, N)), np.zeros(N), np.zeros(N), np.zeros(N)
        for ln, (j, i) in enumerate(links):
            w, a = wgt[k, ln], age[k, ln]
            if w <= 0 or not reach[i]:
                continue
            den[i - 1] += w
            if j == 0:
                yl, vl = scn.leader_signal(np.array([t[k] - a]))
                c[i - 1] += w * Q(yl[0])
                cv[i - 1] += w * Q(vl[0])
            else:
                ka = int(round(a / dt))
                if ka == 0:
                    A[i - 1, j - 1] += w  # this sample's value: simultaneous (q = 0 in these cases)
                else:
                    c[i - 1] += w * Q(yf[k - ka, j - 1])
                    cv[i - 1] += w * Q(vf[k - ka, j - 1])
        held = ~reach[1:]
        M = np.diag(np.where(held, 1.0, den)) - np.where(held[:, None], 0.0, A)
        yf[k] = np.linalg.solve(M, np.where(held, yf[k - 1] + dt * vf[k - 1], c))
        vf[k] = np.linalg.solve(M, np.where(held, vf[k - 1], cv))
    return yf


@pytest.mark.parametrize("extra", [
    {"network__period": 0.003, "network__jitter": 0.004, "network__loss": 0.2},
    {"network__delay": 0.002, "network__quantization": 0.01, "network__link_mtbf": 0.3, "network__link_mttr": 0.1},
    {"network__schedule": "fig4_three_parts", "network__jitter": 0.002},
])  # fmt: skip
def test_the_floor_kernel_is_a_dense_solve_of_the_ideal_followers(extra):
    res = arms.run("example2", "analytic", duration=1.5, simulation__store_every=1, simulation__store_dtype="float64",
                   **extra)  # fmt: skip
    ref = _reference(res)
    np.testing.assert_allclose(res["y_floor"], ref, atol=1e-10)
    assert res.metrics["network"]["lag_floor_clamped_messages"] == 0


def test_the_ideal_network_has_no_floor_and_the_published_metrics_stay():
    res = arms.run("example2", "analytic", duration=2.0)
    net = res.metrics["network"]
    assert net["model"] == "ideal" and net["lag_floor_rms"] == 0.0 and "y_floor" not in res.signals
    assert net["excess_over_floor"] == res.metrics["rms_tracking_error_settled"]


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_on_fig4_the_floor_is_the_error_at_long_delays_and_the_predictor_cuts_it(plant):
    """With the paper's gains on Fig. 4 the settled error at 10 ms is its lag floor (within 10 %); the
    linear predictor brings it below 0.3 of the run without it."""
    plain = arms.run("example2", plant, network__delay=0.01)
    pred = arms.run("example2", plant, network__delay=0.01, network__predictor="linear")
    rms, floor = plain.metrics["rms_tracking_error_settled"], plain.metrics["network"]["lag_floor_rms"]
    assert abs(rms - floor) <= 0.1 * rms, (rms, floor)
    assert pred.success and pred.metrics["rms_tracking_error_settled"] <= 0.3 * rms
    assert pred.metrics["network"]["lag_floor_rms"] < 0.1 * floor  # the predicted ideal follower lags less


def test_the_oracle_tracks_within_its_floor_under_a_network():
    res = arms.run("example2", "analytic", controller__kind="oracle", network__delay=0.003)
    net = res.metrics["network"]
    assert res.success and res.metrics["rms_tracking_error_settled"] <= net["lag_floor_rms"] + 0.01
    assert res.metrics["rms_tracking_error_settled"] < 0.02  # before: 1.417 rad, the RMS of y0 itself


TOLERANCE = 0.01  # [rad] the stated tolerance over the floor: every kind at 10 ms on Fig. 4


@pytest.mark.parametrize("kind", CONTROLLERS.builtin_names())
def test_every_controller_kind_tracks_within_its_floor_under_a_delay(kind):
    base = arms.load("example2", network__delay=0.01)
    raw = base.as_dict()
    raw["controller"] = controller_table(raw["controller"], kind)
    res = arms.run(build_scenario(raw, source="test"), "analytic")
    net = res.metrics["network"]
    assert res.success and net["excess_over_floor"] <= TOLERANCE, (kind, net["excess_over_floor"])


def test_the_published_delay_table_is_what_a_run_gives():
    """docs/network-effects.md's 10 ms cell of Example 2 (analytic): settled RMS and floor as a run gives them."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "network-effects.md").read_text()
    table = doc[doc.index("## Constant delay") :].split("\n\n")[1].splitlines()
    head = [c.strip() for c in table[0].strip("|").split("|")]
    row = next(r for r in table if r.startswith("| example2 on analytic"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    rms, floor, _ = (float(v) for v in re.split(r" / ", cells[head.index("10.0")]))
    res = arms.run("example2", "analytic", network__delay=0.01)
    assert float(f"{res.metrics['rms_tracking_error_settled']:.4g}") == rms
    assert float(f"{res.metrics['network']['lag_floor_rms']:.3g}") == floor
