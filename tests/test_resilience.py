"""Attacks and resilience: the graph's robustness against graphs known by hand and against an
independent enumeration; the attack models against what each must send; the W-MSR filter
against its definition; the bundled resilient scenario's targets on both plants."""

import json

import numpy as np
import pytest

from arms.cli import main
from arms.design.robustness import r_robustness, robustness, rs_robustness


def _complete(n):
    return np.ones((n, n)) - np.eye(n)


@pytest.mark.parametrize("n", range(2, 16))
def test_a_complete_digraph_of_n_followers_is_ceil_n_over_2_robust(n):
    r = r_robustness(_complete(n))
    assert r["exact"] and r["r"] == -(-n // 2)


def test_robustness_of_graphs_known_by_hand():
    chain = np.zeros((5, 5))
    for i in range(1, 5):
        chain[i, i - 1] = 1.0  # i-1 -> i
    assert r_robustness(chain)["r"] == 1  # a rooted tree: 1-robust, not 2
    star_in = np.zeros((4, 4))
    star_in[0, 1:] = 1.0  # 1 hears everyone, nobody hears 1: {2} and {3} are not reachable
    assert r_robustness(star_in)["r"] == 0
    ring = np.zeros((12, 12))
    for i in range(12):
        for d in (1, 2, 3):
            ring[i, (i + d) % 12] = ring[i, (i - d) % 12] = 1.0
    rr = r_robustness(ring)
    assert rr["r"] == 3
    s1, s2 = (np.array(s) - 1 for s in rr["witness"])  # neither set of the witness is 4-reachable
    for s in (s1, s2):
        outside = ring[s][:, np.setdiff1d(np.arange(12), s)].sum(axis=1)
        assert outside.max() <= 3 and len(set(s1) & set(s2)) == 0
    rep = robustness(ring, np.ones(12))
    assert rep["max_f_total"] == 1 and rep["leader"]["n_pinned"] == 12


@pytest.mark.parametrize("seed", range(12))
def test_the_programme_agrees_with_enumerating_every_pair(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 8))
    a = (rng.random((n, n)) < rng.uniform(0.3, 0.9)).astype(float)
    np.fill_diagonal(a, 0.0)
    by_pairs = max([r for r in range(0, n + 1) if rs_robustness(a, r) >= 1], default=0)
    assert r_robustness(a)["r"] == by_pairs


def test_arms_analyze_json_gives_r_robustness(capsys):
    assert main(["analyze", "example2", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["r_robustness"] == 1 and rep["robustness"]["leader"]["pinned"] == [1]


# -- the attack models, against what each must send ------------------------------------------------
import arms  # noqa: E402
from arms.attacks import NOISE_BLOCK, build_attack  # noqa: E402
from arms.attacks.laws import AI, AS, corrupt_broadcast, deny_or_corrupt_links, dos_active, smooth_step, wmsr_filter  # noqa: E402


def _attack(by="link", **sets):
    scn = arms.load("example2-resilient", controller__resilience_by=by, **{f"attack__{k}": v for k, v in sets.items()})
    g = scn.graph()
    idx, w = _slots(g)
    att, refill = build_attack(scn, idx, w, 2, scn.controller_kind.message_derivatives(2), 3000)
    return scn, att, refill, idx, w


def _slots(g):
    """(N, K) sender in each receiver's slot and its weight, as the network models lay them out."""
    N = g.n_agents
    nbrs = [np.flatnonzero(g.adjacency[i] > 0) for i in range(N)]
    K = max(len(n) for n in nbrs)
    idx, w = np.zeros((N, K), np.int64), np.zeros((N, K))
    for i, n in enumerate(nbrs):
        idx[i, : len(n)] = n
        w[i, : len(n)] = g.adjacency[i, n]
    return idx, w


def _true(k):
    return np.stack([np.sin(0.01 * k + np.arange(12)), np.cos(0.01 * k + np.arange(12))], axis=1)


@pytest.mark.parametrize(("kind", "offset"), [("bias", lambda tau: 0.7), ("ramp", lambda tau: 0.7 * tau)])
def test_bias_and_ramp_add_their_offset_to_every_entry_of_the_attackers_only(kind, offset):
    _, att, _, _, _ = _attack(kind=kind, agents=[3, 8], magnitude=0.7, start=0.5)
    dt = 1e-3
    for k in (0, 499, 500, 1234, 2999):
        sent = _true(k)
        corrupt_broadcast(att, sent, k, k * dt)
        want = _true(k)
        tau = k * dt - 0.5
        if tau >= 0:
            want[[2, 7]] += offset(tau)
        np.testing.assert_allclose(sent, want, rtol=0, atol=1e-15)


def test_noise_is_drawn_by_sample_index_whatever_the_chunks():
    _, att, refill, _, _ = _attack(kind="noise", agents=[5], magnitude=0.3)
    got = {}
    for k0, rows in ((0, 3000), (3000, 700), (2500, 1300)):  # overlapping chunks of other sizes
        refill(k0, rows)
        for k in range(k0, k0 + rows, 97):
            sent = _true(k)
            corrupt_broadcast(att, sent, k, k * 1e-3)
            d = sent - _true(k)
            assert np.all(d[np.arange(12) != 4] == 0.0)
            got.setdefault(k, d[4].copy())
            np.testing.assert_array_equal(got[k], d[4])
    # and the draws are the documented ones: block b of NOISE_BLOCK samples from (seed, 0xA77AC, b)
    block = np.random.default_rng([0, 0xA77AC, 2522 // NOISE_BLOCK]).standard_normal((NOISE_BLOCK, 1, 2))
    np.testing.assert_allclose(got[2522], 0.3 * block[2522 % NOISE_BLOCK, 0], rtol=1e-15)  # (2522 = 26·97)


def test_replay_sends_the_attackers_own_message_of_lag_seconds_before():
    _, att, _, _, _ = _attack(kind="replay", agents=[2], magnitude=0.25, start=0.1)
    lag = 250
    for k in range(0, 1200):
        sent = _true(k)
        corrupt_broadcast(att, sent, k, k * 1e-3)
        if k * 1e-3 < 0.1:
            np.testing.assert_array_equal(sent, _true(k))
        else:
            np.testing.assert_array_equal(sent[1], _true(k - lag)[1] if k >= lag else _true(0)[1])
            np.testing.assert_array_equal(np.delete(sent, 1, axis=0), np.delete(_true(k), 1, axis=0))


def test_the_consistent_attack_broadcasts_the_derivative_of_its_false_offset():
    _, att, _, _, _ = _attack(kind="consistent", agents=[4], magnitude=0.8, ramp_time=1.5)
    dt = 1e-3
    off = []
    for k in range(0, 2500):
        sent = _true(k)
        corrupt_broadcast(att, sent, k, k * dt)
        off.append(sent[3] - _true(k)[3])
    off = np.array(off)
    np.testing.assert_allclose(off[-1], [0.8, 0.0], atol=1e-12)  # the full offset after ramp_time, no velocity
    # the velocity entry's offset is the time derivative of the output entry's (central differences)
    grad = np.gradient(off[:, 0], dt)
    smooth = np.abs(np.arange(off.shape[0]) - 1500) > 1  # (s is C¹ at τ = ramp_time: central differences err there)
    smooth[[0, -1]] = False
    np.testing.assert_allclose(grad[smooth], off[smooth, 1], atol=2e-6)
    s, sdot = smooth_step(0.75, 1.5)
    assert s == pytest.approx(0.5) and sdot == pytest.approx(0.5 * np.pi / 1.5)


def test_false_data_on_a_link_reaches_that_receiver_only():
    scn, att, _, idx, w = _attack(kind="bias", links=[[2, 3]], magnitude=0.4)
    recv = np.ones((12, idx.shape[1], 2))
    age, lead = np.zeros(idx.shape), np.zeros((12, 3))
    deny_or_corrupt_links(att, recv, age, lead, 10, 0.01)
    slot = int(np.flatnonzero((idx[2] == 1) & (w[2] > 0))[0])
    want = np.ones_like(recv)
    want[2, slot] += 0.4
    np.testing.assert_array_equal(recv, want)
    with pytest.raises(Exception, match="no link 1 -> 7"):
        _attack(kind="bias", links=[[1, 7]], magnitude=0.4)


def test_denial_of_service_holds_every_message_for_its_share_of_each_period():
    scn, att, _, idx, w = _attack(dos_frequency=2.0, dos_duration=0.3)
    dt, K = 1e-3, 20000
    on = np.array([dos_active(att, k * dt) for k in range(K)])
    assert on.mean() == pytest.approx(0.3, abs=1e-3)
    starts = np.flatnonzero(np.diff(on.astype(int)) == 1) + 1
    assert len(starts) in (39, 40)  # one interval per period of 0.5 s (the first may start at t = 0)
    for p in range(40):  # each period: one interval of 150 samples inside it
        seg = on[p * 500 : (p + 1) * 500]
        assert seg.sum() == 150 and np.all(np.diff(np.flatnonzero(seg)) == 1)
    # during an interval nothing arrives: the receivers hold the last messages and their ages grow
    recv, age, lead = np.zeros((12, idx.shape[1], 2)), np.zeros(idx.shape), np.zeros((12, 3))
    k_off = int(np.flatnonzero(~on)[0])
    k_on = int(np.flatnonzero(on[k_off:])[0]) + k_off
    recv[:] = 5.0
    lead[:] = 2.0
    lead[:, 2] = 0.0
    deny_or_corrupt_links(att, recv, age, lead, k_on - 1, (k_on - 1) * dt)  # the last sample that arrives
    recv[:] = -1.0
    lead[:] = -1.0
    deny_or_corrupt_links(att, recv, age, lead, k_on, k_on * dt)
    assert np.all(recv == 5.0) and np.all(lead[:, :2] == 2.0)
    assert np.allclose(age, dt) and np.allclose(lead[:, 2], dt) and att.stats[AS.dos_samples] == 1


def _wmsr_reference(own, vals, up, F):
    """W-MSR as LeBlanc et al. write it: the F largest values above one's own (all if fewer) and the
    F smallest below are dropped; here a dropped value is one's own."""
    out = vals.copy()
    live = np.flatnonzero(up)
    above = [s for s in live[np.argsort(-vals[live])] if vals[s] > own][:F]
    below = [s for s in live[np.argsort(vals[live])] if vals[s] < own][:F]
    out[above + below] = own
    return out


@pytest.mark.parametrize("F", [1, 2, 3])
def test_wmsr_drops_the_f_largest_above_and_f_smallest_below(F):
    rng = np.random.default_rng(F)
    _, att, _, _, _ = _attack(by="entry")
    assert att.I[AI.wmsr_links] == 0
    att.I[AI.wmsr_f] = F
    N, K, m = 12, 7, 2
    sent = rng.normal(size=(N, m))
    recv = rng.normal(size=(N, K, m))
    w = (rng.random((N, K)) < 0.8).astype(float)
    got = recv.copy()
    wmsr_filter(att, sent, got, w)
    for i in range(N):
        for e in range(m):
            np.testing.assert_array_equal(got[i, :, e], _wmsr_reference(sent[i, e], recv[i, :, e], w[i] > 0, F))


# -- runs ------------------------------------------------------------------------------------------
W = {"controller__resilience": "wmsr", "controller__resilience_f": 1}
NO_FILTER = {"controller__resilience": "none", "controller__resilience_f": 0}


def _normal(plant, **kw):
    return arms.run("example2-resilient", plant, **kw).metrics["rms_tracking_error_settled_normal"]


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_example2_resilient_keeps_the_normal_arms_on_track_under_one_attacker(plant):
    """The issue's targets: with W-MSR (F = 1) on the 3-robust graph, one attacking follower moves
    the normal arms' settled RMS to at most 0.05 rad for every kind up to 1 rad (bias, noise,
    consistent), 0.5 rad/s (ramp) and a 1 s replay; without the filter a 0.5 rad bias moves them
    beyond 0.1 rad; with no attack the filter costs at most 2x."""
    assert arms.load("example2-resilient").controller.resilience == "wmsr"
    clean, clean_filtered = _normal(plant, **NO_FILTER), _normal(plant)
    assert clean_filtered <= 2.0 * clean
    assert _normal(plant, attack__kind="bias", attack__agents=[3], attack__magnitude=0.5, **NO_FILTER) > 0.1
    for kind, mags in (("bias", (0.5, 1.0)), ("noise", (0.5, 1.0)), ("ramp", (0.25, 0.5)), ("replay", (1.0,)),
                       ("consistent", (1.0,))):  # fmt: skip
        for mag in mags:
            rms = _normal(plant, attack__kind=kind, attack__agents=[3], attack__magnitude=mag)
            assert rms <= 0.05, (kind, mag, rms)


def test_attacks_are_the_same_in_another_process_and_for_another_chunk_size():
    import subprocess
    import sys

    from arms.simulate import simulate

    sets = {"attack__kind": "noise", "attack__agents": [2, 9], "attack__magnitude": 0.4, "attack__start": 1.0,
            "attack__dos_frequency": 1.5, "attack__dos_duration": 0.2, "duration": 6.0}  # fmt: skip
    scn = arms.load("example2-resilient", **sets)
    a = simulate(scn, "analytic", progress=False)
    b = simulate(scn, "analytic", progress=False, chunk_steps=333)
    code = (
        "import arms, json; r = arms.run('example2-resilient', 'analytic', **json.loads(__import__('sys').argv[1])); "
        "print(repr(r.metrics['rms_tracking_error_settled']))"
    )
    out = subprocess.run([sys.executable, "-c", code, json.dumps(sets)], capture_output=True, text=True, check=True)
    assert float(out.stdout.strip()) == a.metrics["rms_tracking_error_settled"]  # the same, bit for bit
    # another chunking: the same signals, bit for bit (the metrics' sums are grouped by chunk: to rounding)
    for name in ("y", "u_d", "msg"):
        np.testing.assert_array_equal(a[name], b[name])
    assert b.metrics["rms_tracking_error_settled"] == pytest.approx(a.metrics["rms_tracking_error_settled"], rel=1e-13)
    att = a.metrics["attack"]
    assert att["agents"] == [2, 9] and att["dos_fraction"] == pytest.approx(0.2, abs=0.01)
    assert a.metrics["normal_agents"] == [1, 3, 4, 5, 6, 7, 8, 10, 11, 12]


def test_off_by_default_and_no_messages_signal():
    r = arms.run("example2", "analytic", duration=1.0)
    assert r.metrics["attack"] is None and r.metrics["detector"] is None
    assert "msg" not in r.signals
    assert r.metrics["rms_tracking_error_settled_normal"] == r.metrics["rms_tracking_error_settled"]
    assert "attack" not in arms.load("example2").as_dict()


def test_the_detector_flags_the_biased_attacker_and_no_honest_arm():
    sets = {"detector__enabled": True, "attack__start": 5.0, "attack__agents": [3]}
    clean = arms.run("example2-resilient", "analytic", detector__enabled=True).metrics["detector"]
    assert clean["flagged"] == [] and max(clean["peak_residual"]) < clean["threshold"]
    biased = arms.run("example2-resilient", "analytic", attack__kind="bias", attack__magnitude=0.5, **sets)
    (flag,) = biased.metrics["detector"]["flagged"]
    assert flag["agent"] == 3 and 5.0 <= flag["time"] <= 5.0 + 2.0 + 1e-9  # within a window of the start
    # the consistent attack passes the test by construction (said in the docs): not flagged
    sly = arms.run("example2-resilient", "analytic", attack__kind="consistent", attack__magnitude=1.0, **sets)
    assert sly.metrics["detector"]["flagged"] == []


@pytest.mark.parametrize(
    ("sets", "says"),
    [
        ({"attack__kind": "bias", "attack__agents": [3]}, "needs magnitude > 0"),
        ({"attack__kind": "bias", "attack__magnitude": 0.5}, "needs attack.agents or attack.links"),
        ({"attack__agents": [3]}, "say the kind"),
        ({"attack__kind": "bias", "attack__agents": [13], "attack__magnitude": 0.5}, "not in 1..12"),
        ({"attack__kind": "replay", "attack__links": [[1, 2]], "attack__magnitude": 0.5}, "not links"),
        ({"attack__dos_frequency": 1.0}, "both dos_frequency"),
        ({"attack__dos_frequency": 1.0, "attack__dos_duration": 1.0}, "dos_duration"),
        ({"controller__resilience_f": 0}, "resilience_f >= 1"),
    ],
)
def test_bad_attacks_are_one_line(sets, says):
    from arms.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=says) as exc:
        arms.run("example2-resilient", "analytic", duration=0.1, **sets)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("F", [1, 2])
def test_wmsr_by_link_drops_the_links_of_the_f_extreme_outputs_for_one_sample(F):
    """By link: ranked by the output entry, the F largest above y_i and the F smallest below lose their
    link for this sample (weight 0, every entry kept as received); the step after puts them back."""
    from arms.attacks.laws import wmsr_restore

    rng = np.random.default_rng(10 + F)
    _, att, _, _, _ = _attack(by="link")
    assert att.I[AI.wmsr_links] == 1 and att.I[AI.wmsr_f] == 1
    att.I[AI.wmsr_f] = F
    N, K = 12, att.w_kept.shape[1]
    sent = rng.normal(size=(N, 2))
    recv = rng.normal(size=(N, K, 2))
    w0 = (rng.random((N, K)) < 0.8) * rng.uniform(0.5, 2.0, (N, K))
    w, got = w0.copy(), recv.copy()
    wmsr_filter(att, sent, got, w)
    np.testing.assert_array_equal(got, recv)  # the messages are untouched
    for i in range(N):
        kept = _wmsr_reference(sent[i, 0], recv[i, :, 0], w0[i] > 0, F) == recv[i, :, 0]
        np.testing.assert_array_equal(w[i], np.where(kept, w0[i], 0.0))
    wmsr_restore(att, w)
    np.testing.assert_array_equal(w, w0)


def test_the_docs_table_of_the_bundled_scenario_is_what_a_run_gives():
    """docs/resilience.md (scripts/resilience.py): two cells of its table against fresh runs."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "resilience.md").read_text()
    table = text.split("## The bundled scenario `example2-resilient`")[1].split("## Reading")[0]
    cells = {ln.split("|")[1].strip(): ln.split("|")[2].strip() for ln in table.splitlines() if ln.startswith("| ")}
    assert float(cells["clean"]) == pytest.approx(_normal("analytic"), rel=5e-3)
    biased = _normal("analytic", attack__kind="bias", attack__agents=[3], attack__magnitude=1.0)
    assert float(cells["bias 1"]) == pytest.approx(biased, rel=5e-3)


@pytest.mark.parametrize("kind", ["coop-nn", "coop-observer"])
def test_the_filter_serves_every_controller_kind(kind):
    """W-MSR sits in the loop between the network and any controller: a baseline on the resilient graph
    (its [controller] as the league builds it, with the filter carried over) keeps the normal arms where
    they are without the attack, while without the filter a 0.5 rad bias moves them beyond 0.1 rad."""
    from arms.campaigns.league import controller_table
    from arms.scenario import build_scenario

    raw = arms.load("example2-resilient").as_dict()
    raw["controller"] = controller_table(raw["controller"], kind)
    assert raw["controller"]["resilience"] == "wmsr" and raw["controller"]["resilience_f"] == 1
    filtered = build_scenario(raw)
    plain = filtered.replace("controller.resilience='none'", "controller.resilience_f=0")
    bias = ("attack.kind='bias'", "attack.agents=[3]", "attack.magnitude=0.5")
    clean = arms.run(plain, "analytic").metrics["rms_tracking_error_settled_normal"]
    assert arms.run(plain.replace(*bias), "analytic").metrics["rms_tracking_error_settled_normal"] > 0.1
    defended = arms.run(filtered.replace(*bias), "analytic").metrics["rms_tracking_error_settled_normal"]
    assert defended <= 1.1 * clean


def test_the_command_line_says_the_normal_agents_error_under_an_attack(tmp_path, capsys):
    argv = ["run", "example2-resilient", "--plant", "analytic", "--duration", "2", "--no-rrd", "--no-progress",
            "--set", "attack.kind=bias", "--set", "attack.agents=[3]", "--set", "attack.magnitude=0.5",
            "--out", str(tmp_path / "r")]  # fmt: skip
    assert main(argv) == 0
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert f"over the normal agents (not attacking) {m['rms_tracking_error_settled_normal']:.4g} rad" in (
        capsys.readouterr().out
    )
