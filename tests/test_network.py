"""Networked messages: with every effect off a run is the ideal one bit for bit; a delay of k samples
is the ideal loop fed by hand with k-sample-old messages; loss, bursts, switching, failures, traces
and the refusal of bad values."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from arms.cli import main
from arms.core.abi import call_broadcast, call_step
from arms.loop import actuate
from arms.scenario import ScenarioError, load_scenario
from arms.simulate import prepare, simulate
from controllers.graph import Graph

SHORT = "simulation.duration=0.4"
FULL = ["simulation.store_every=1", "simulation.store_dtype=float64"]  # these tests read every sample


def _run(*sets, plant="analytic", scenario="example2"):
    return simulate(load_scenario(scenario, [SHORT, *FULL, *sets]), plant, progress=False)


def _same(a, b, skip=("net_", "y_floor")):  # the network's statistics and its lag floor
    assert a.message == b.message
    for name, x in a.signals.items():
        if not any(name.startswith(p) for p in skip):
            np.testing.assert_array_equal(x, b.signals[name], err_msg=name)


class NetStats:
    """The network statistics of a run by name (``net_sent`` as ``.sent``, ...)."""

    def __init__(self, res):
        self._s = res.signals

    def __getattr__(self, name):
        return self._s[f"net_{name}"]


def _same_stats(a, b):
    names = [k for k in a.signals if k.startswith("net_")]
    assert names and names == [k for k in b.signals if k.startswith("net_")]
    for k in names:
        np.testing.assert_array_equal(a.signals[k], b.signals[k], err_msg=k)


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_zero_effects_are_the_ideal_run_bit_for_bit(plant):
    ref = _run(plant=plant)
    assert ref.metrics["network"]["model"] == "ideal"
    for sets in (["network.delay=0.0", "network.loss=0.0", "network.period=0.001"], ["network.model=ideal"]):
        _same(_run(*sets, plant=plant), ref, skip=())


def _by_hand(scn, d: int):
    """The ideal loop with every message (the leader's too) k = d samples old: the messages of the first
    d samples are the one of t = 0, which reaches every receiver."""
    prep = prepare(scn, "analytic")
    ctrl, act, net = prep.ctrl, prep.act, prep.network
    plant = prep.plant
    N, dt, K = prep.n_agents, scn.simulation.dt, prep.n_samples
    idx = np.ascontiguousarray(net.nbr_index, np.int64)
    w, b = np.array(net.weights, float), np.array(net.pinning, float)
    history, ys, uds = [], [], []
    Y0, Y0D = scn.leader_signal(np.arange(K) * dt)
    for k in range(K):
        x = plant.state()
        meas = np.ascontiguousarray(x)
        sent = np.zeros((N, prep.built.message_size))
        call_broadcast(ctrl.broadcast, ctrl.P, ctrl.IP, ctrl.S, meas, sent)
        history.append((sent, Y0[k], Y0D[k]))
        kk = max(0, k - d)
        old, y0, y0d = history[kk]
        recv = np.ascontiguousarray(old[idx])
        age = np.full(idx.shape, (k - kk) * dt)
        lead = np.zeros((N, 3))
        lead[:, 0], lead[:, 1], lead[:, 2] = y0, y0d, (k - kk) * dt
        u_d = np.zeros(N)
        rec = np.zeros((N, prep.built.width))
        assert call_step(ctrl.step, ctrl.P, ctrl.IP, ctrl.S, k * dt, meas, recv, age, w, b, lead, u_d, rec, 0) == 0
        v, u, th = np.zeros(N), np.zeros(N), np.zeros(N)
        actuate(act, u_d, v, u, th)
        ys.append(x[:, 0].copy())
        uds.append(u_d.copy())
        plant.step(u, k * dt, dt)
    return np.array(ys), np.array(uds)


@pytest.mark.parametrize("d", [1, 3, 7])
def test_a_delay_of_k_samples_is_the_ideal_loop_fed_k_sample_old_messages(d):
    scn = load_scenario("example2", [SHORT, *FULL, f"network.delay={d * 0.001}"])
    res = simulate(scn, "analytic", progress=False)
    y, u_d = _by_hand(load_scenario("example2", [SHORT, *FULL]), d)
    np.testing.assert_array_equal(res.signals["y"], y)
    np.testing.assert_array_equal(res.signals["u_d"], u_d)
    ages = res.signals["net_link_age"]  # 16 follower links of Fig. 4 and the leader's
    np.testing.assert_allclose(ages[d:], d * 1e-3, rtol=0, atol=1e-12)


def _trace(tmp_path, rows) -> Path:
    p = tmp_path / "trace.csv"
    p.write_text("t_send,from,to,delay\n" + "".join(f"{t},{a},{b},{d}\n" for t, a, b, d in rows))
    return p


def test_a_link_that_loses_everything_holds_its_first_message(tmp_path):
    """Loss = 1 on link 1 -> 2 only (a trace): agent 2 keeps agent 1's message of t = 0 for ever."""
    trace = _trace(tmp_path, [(0.0, 1, 2, "lost")])
    res = _run(f'network.trace="{trace}"')
    links, L = _links(res)
    ln = links.index((1, 2))
    ages = res.signals["net_link_age"]
    np.testing.assert_allclose(ages[:, ln], res.time, atol=1e-12)  # the age is the time: never refreshed
    others = np.delete(ages, ln, axis=1)
    assert np.all(others == 0.0)
    # and agent 2's consensus error is that of y_1(0): z_{2,1} = Σ a_2j (y_2 − y_j) with y_1 held at t = 0
    g = res.scenario.graph()
    y, z = res.signals["y"], res.signals["z"][:, :, 0]
    held = y.copy()
    held[:, 0] = y[0, 0]
    expected = (g.adjacency[1] * (y[:, 1:2] - held)).sum(axis=1) + g.pinning[1] * (y[:, 1] - res.signals["y0"])
    np.testing.assert_allclose(z[:, 1], expected, atol=1e-12)


@pytest.mark.parametrize("burst", [None, 4.0])
def test_long_run_loss_and_burst_length(burst):
    sets = ["simulation.duration=20", "network.loss=0.2", *FULL] + ([f"network.loss_burst={burst}"] if burst else [])
    res = simulate(load_scenario("example2", sets), "analytic", progress=False)
    net = NetStats(res)
    ages = net.link_age
    fresh = np.isclose(ages, 0.0)  # at period = dt a packet arrived this sample iff its age is 0
    lost = ~fresh[1:]
    assert lost.mean() == pytest.approx(0.2, abs=0.01)
    runs = []
    for col in lost.T:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], col.astype(int), [0]])))
        runs += list(edges[1::2] - edges[::2])
    expected = burst if burst else 1.0 / (1.0 - 0.2)
    assert np.mean(runs) == pytest.approx(expected, rel=0.05)
    assert res.metrics["network"]["delivered_fraction"] == pytest.approx(0.8, abs=0.01)


def _schedule(tmp_path, switches, repeat=None) -> Path:
    p = tmp_path / "schedule.toml"
    rows = ", ".join(f'[{t}, "{f}"]' for t, f in switches)
    p.write_text(f"switches = [{rows}]\n" + (f"repeat = {repeat}\n" if repeat else ""))
    return p


FIG4 = Path(__file__).resolve().parents[1] / "assets" / "graphs" / "fig4_reconstruction.toml"


def _fig4_variant(tmp_path, name: str, edges: dict | None = None, silent: tuple = ()) -> Path:
    """The Fig. 4 graph with a_ij set as ``edges`` {(i, j): a_ij} says (0-based) and the agents of
    ``silent`` hearing nobody, written to ``tmp_path/name.toml``."""
    g = Graph.from_toml(FIG4)
    a = g.adjacency.copy()
    for (i, j), w in (edges or {}).items():
        a[i, j] = w
    for i in silent:
        a[i, :] = 0.0
    path = tmp_path / f"{name}.toml"
    Graph(a, g.pinning, name=name).to_toml(path)
    return path


def _links(res):
    scn = res.scenario
    links = scn.build_network(scn.graph(), 2).info["links"]
    return links, len(links)


def test_a_schedule_of_identical_graphs_is_the_fixed_graph(tmp_path):
    sched = _schedule(tmp_path, [(0.0, FIG4), (0.1, FIG4), (0.25, FIG4)])
    _same(_run(f'network.schedule="{sched}"'), _run())


def test_a_switch_changes_the_neighbours_exactly_at_its_start(tmp_path):
    # agent 5 stops hearing agent 2 (its only link) and hears agent 3 instead
    other = _fig4_variant(tmp_path, "other", edges={(4, 1): 0.0, (4, 2): 1.5})
    sched = _schedule(tmp_path, [(0.0, FIG4), (0.123, other)])
    res = _run(f'network.schedule="{sched}"')
    links, L = _links(res)
    weights = res.signals["net_link_weight"]
    k = 123
    for link, before, after in (((2, 5), 2.0, 0.0), ((3, 5), 0.0, 1.5), ((1, 2), 1.0, 1.0)):
        col = weights[:, links.index(link)]
        assert np.all(col[:k] == before) and np.all(col[k:] == after), link


def test_an_agent_that_hears_nobody_holds_its_virtual_control(tmp_path):
    """Every link of agent 5 down for 0.1 s: (23) is undefined; z_{5,1} = 0 and the run stays finite."""
    gap = _fig4_variant(tmp_path, "gap", silent=(4,))
    sched = _schedule(tmp_path, [(0.0, FIG4), (0.1, gap), (0.2, FIG4)])
    res = _run(f'network.schedule="{sched}"')
    assert res.success
    z = res.signals["z"][:, 4, 0]
    t = res.time
    window = (t >= 0.1 - 1e-9) & (t < 0.2 - 1e-9)
    assert np.all(z[window] == 0.0) and np.all(z[~window][1:] != 0.0)
    # α_{5,1} = ᾱ_{5,1}: the filter does not move, so ᾱ = x̂_{5,2} − z_{5,2} stays where it was
    abar = res.signals["xhat"][:, 4, 1] - res.signals["z"][:, 4, 1]
    assert np.ptp(abar[window]) < 1e-12 < np.ptp(abar[~window])
    # and Δ̂_{5,1} only leaks: Δ̂(k + 1) / Δ̂(k) is the leak factor, the same at every sample of the gap
    d1 = res.signals["Delta1"][:, 4, 0] if res.signals["Delta1"].ndim == 3 else res.signals["Delta1"][:, 4]
    ratio = d1[1:][window[:-1] & window[1:]] / d1[:-1][window[:-1] & window[1:]]
    assert np.ptp(ratio) < 1e-12 and ratio[0] < 1.0
    assert np.all(np.isfinite(res.signals["u_d"]))
    s = res.metrics["network"]["schedule"]
    assert [x["leader_reaches_all"] for x in s["graphs"]] == [True, False, True] and s["union_leader_reaches_all"]
    assert [(w["t0"], w["leader_reaches_all"]) for w in s["windows"]] == [(0.0, True), (0.1, True), (0.2, True)]
    assert s["jointly_connected"]


def test_the_schedule_report_gives_each_dwell_window_its_union(tmp_path):
    from arms.network.standard import read_schedule

    gap = _fig4_variant(tmp_path, "gap", silent=(4,))
    ends_cut = read_schedule(_schedule(tmp_path, [(0.0, FIG4), (0.5, gap)])).report(2.0)
    assert [(w["t0"], w["t1"], w["unreachable"]) for w in ends_cut["windows"]] == [(0.0, 2.0, []), (0.5, 2.0, [5])]
    assert not ends_cut["jointly_connected"] and ends_cut["union_leader_reaches_all"]  # runs, reported as cut off
    periodic = read_schedule(_schedule(tmp_path, [(0.0, gap), (0.5, FIG4)], repeat=1.0)).report(20.0)
    assert [(w["t0"], w["t1"], w["graphs"]) for w in periodic["windows"]] == [
        (0.0, 1.0, ["gap", "fig4_reconstruction"])
    ]
    assert periodic["jointly_connected"]


def test_a_link_that_is_down_carries_nothing_and_holds_its_last_packet(tmp_path):
    """Link 2 -> 5 absent from the graph over [0.1, 0.2) s: it sends nothing, its weight is 0 and agent 5
    holds the packet of t = 0.099 s (its age grows sample by sample); at 0.2 s it is back, fresh."""
    other = _fig4_variant(tmp_path, "other", edges={(4, 1): 0.0, (4, 2): 1.0})  # agent 5 hears 3 meanwhile
    res = _run(f'network.schedule="{_schedule(tmp_path, [(0.0, FIG4), (0.1, other), (0.2, FIG4)])}"')
    links, L = _links(res)
    net = NetStats(res)
    ln = links.index((2, 5))
    age, weight = net.link_age[:, ln], net.link_weight[:, ln]
    sent, arrived = net.link_sent[:, ln], net.link_arrived[:, ln]
    k = np.arange(age.size)
    gap = (k >= 100) & (k < 200)
    np.testing.assert_allclose(age[gap], (k[gap] - 99) * 1e-3, atol=1e-12)
    assert np.all(age[~gap] == 0.0) and np.all(weight[gap] == 0.0) and np.all(weight[~gap] == 2.0)
    assert np.all(np.diff(sent)[gap[1:]] == 0.0) and np.all(np.diff(sent)[~gap[1:]] == 1.0)
    np.testing.assert_array_equal(sent, arrived)  # no delay, no loss: each packet sent arrives at once
    # the totals: every link with a weight sends at each sample; link 3 -> 5 only in the gap
    ln35 = links.index((3, 5))
    n_up = (net.link_weight > 0).sum(axis=1)
    np.testing.assert_array_equal(net.sent[1:], n_up[1:])
    assert np.all(net.link_weight[:, ln35][gap] == 1.0) and np.all(net.link_weight[:, ln35][~gap] == 0.0)


def test_jitter_reorders_and_the_receiver_keeps_the_newest_by_send_time():
    """Jitter of 10 ms, no delay: packets overtake each other. On every link the held packet's send
    time never goes back, jumps over overtaken packets, and is at most 10 samples old."""
    res = _run("network.jitter=0.01")
    links, L = _links(res)
    ages = res.signals["net_link_age"]
    k = np.arange(ages.shape[0])[:, None]
    held = k - np.rint(ages / 1e-3)  # the send sample of the packet held
    assert np.all(np.diff(held, axis=0) >= 0)  # never an older packet over a newer one
    assert np.any(np.diff(held, axis=0) > 1)  # packets were overtaken (skipped)
    assert np.all(ages[1:] >= 1e-3 - 1e-12) and np.all(ages <= 0.010 + 1e-12)
    arrived, sent = res.signals["net_arrived"], res.signals["net_sent"]
    assert np.any(arrived > sent)  # arrivals bunch
    assert abs(arrived.sum() - sent.sum()) <= 10 * L  # nothing lost: all but the last ones in flight arrive


def test_the_leader_off_the_network_reaches_the_pinned_agents_exactly():
    res = _run("network.delay=0.005", "network.leader=false")
    links, L = _links(res)
    ages = res.signals["net_link_age"]
    lead = [n for n, (a, _) in enumerate(links) if a == 0]
    others = [n for n, (a, _) in enumerate(links) if a != 0]
    assert lead and np.all(ages[:, lead] == 0.0)
    np.testing.assert_allclose(ages[5:, others], 0.005, atol=1e-12)
    # the pinned agents' z_{i,1} use y0 of this very sample
    g = res.scenario.graph()
    i = lead and links[lead[0]][1] - 1
    on = _run("network.delay=0.005")
    assert not np.array_equal(on.signals["z"][:, i, 0], res.signals["z"][:, i, 0])
    assert g.pinning[i] > 0


def test_the_shipped_trace_replays_its_delays_and_losses():
    """wifi_fig4_example: on link 1 -> 2 the row of t = 0.05 s says 1.7 ms: the packet sent at 0.05 s
    arrives 2 samples later; every row in force is applied to each send until the next row."""
    res = _run('network.trace="wifi_fig4_example"', "simulation.duration=0.3")
    links, L = _links(res)
    ages = res.signals["net_link_age"][:, links.index((1, 2))]
    from arms.network.standard import read_trace

    rows = read_trace(Path(res.scenario.network.trace), 12)[(1, 2)]
    d = {int(round(t / 1e-3)): d for t, d in rows}
    assert d[50] == pytest.approx(0.0017) and d[0] == pytest.approx(0.008)
    # sends 0..49 take 8 ms: the first arrives at sample 8; before, the packet of t = 0 is held (age k)
    np.testing.assert_allclose(ages[1:8], np.arange(1, 8) * 1e-3, atol=1e-12)
    np.testing.assert_allclose(ages[8:50], 8e-3, atol=1e-12)
    # from sample 50 on, 2-sample delays overtake the 8-sample ones in flight
    np.testing.assert_allclose(ages[52:100], 2e-3, atol=1e-12)
    assert res.metrics["network"]["delivered_fraction"] < 1.0


def test_the_compiled_and_stepwise_backends_carry_the_network_alike():
    sets = ["network.delay=0.003", "network.loss=0.2", "network.loss_burst=3.0", "network.jitter=0.002"]
    a = _run(*sets, "simulation.backend=compiled", plant="mujoco")
    b = _run(*sets, "simulation.backend=stepwise", plant="mujoco")
    assert a.metrics["backend"] == "compiled" and b.metrics["backend"] == "stepwise"
    _same_stats(a, b)
    np.testing.assert_allclose(a.signals["y"], b.signals["y"], rtol=0, atol=1e-12)


# every effect of the network model that draws random numbers
RANDOM_EFFECTS = [
    "network.loss=0.3",
    "network.loss_burst=2.0",
    "network.jitter=0.004",
    "network.link_mtbf=0.2",
    "network.link_mttr=0.05",
]


def test_same_seed_same_drops_across_processes(tmp_path):
    sets = [*RANDOM_EFFECTS, "simulation.seed=7"]
    here = _run(*sets)
    code = (
        "import sys, numpy as np\nfrom arms.scenario import load_scenario\nfrom arms.simulate import simulate\n"
        "r = simulate(load_scenario('example2', sys.argv[1:]), 'analytic', progress=False)\n"
        "np.savez(sys.argv[1].split('=')[0] + '.npz', net=r.signals['net_link_age'], y=r.signals['y'])\n"
    )
    r = subprocess.run([sys.executable, "-c", code, SHORT, *FULL, *sets], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    there = np.load(tmp_path / "simulation.duration.npz")
    np.testing.assert_array_equal(there["net"], here.signals["net_link_age"])
    np.testing.assert_array_equal(there["y"], here.signals["y"])
    other = _run(*sets[:-1], "simulation.seed=8")
    assert not np.array_equal(other.signals["net_link_age"], here.signals["net_link_age"])  # the seed matters


def test_the_chunking_of_the_loop_never_changes_the_draws():
    """Losses, jitter, failure chains and sensor noise follow the sample index, not the chunk."""
    sets = [*RANDOM_EFFECTS, "reality.sensor_noise_std=0.001"]
    scn = load_scenario("example2", [SHORT, *FULL, *sets])
    whole = simulate(scn, "mujoco", progress=False, chunk_steps=400)
    assert whole.metrics["steps"] == 400
    for rows in (1, 37, 150):
        parts = simulate(scn, "mujoco", progress=False, chunk_steps=rows)
        _same_stats(parts, whole)
        np.testing.assert_array_equal(parts.signals["y"], whole.signals["y"])


BAD = [
    (["network.delay=-0.001"], "network.delay"),
    (["network.jitter=-1"], "network.jitter"),
    (["network.loss=1.5"], "network.loss"),
    (["network.loss=-0.1"], "network.loss"),
    (["network.loss=0.5", "network.loss_burst=0.5"], "network.loss_burst"),
    (["network.loss=0.8", "network.loss_burst=2.0"], "max(1, loss/(1 - loss)) = 4"),
    (["network.loss=1.0", "network.loss_burst=5.0"], "leave loss_burst unset"),
    (["network.period=0.0015"], "network.period"),
    (["network.link_mtbf=1.0"], "network.link_mtbf"),
    (["network.quantization=-0.1"], "network.quantization"),
    (["network.schedule=nope.toml"], "network.schedule"),
    (["network.trace=nope.csv"], "network.trace"),
    (["network.model=carrier_pigeon"], "network.model"),
]


@pytest.mark.parametrize("sets, field", BAD, ids=[b[1] for b in BAD])
def test_bad_network_values_are_refused_naming_the_key(sets, field, tmp_path, capsys):
    argv = ["run", "example2", "--duration", "0.2", "--no-progress", "--no-rrd", "--out", str(tmp_path / "o")]
    for s_ in sets:
        argv += ["--set", s_]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and field in err, err


def test_schedules_of_other_sizes_or_never_spanning_are_refused(tmp_path):
    small = tmp_path / "small.toml"
    Graph(np.zeros((3, 3)), np.array([1.0, 1.0, 1.0]), name="s").to_toml(small)
    with pytest.raises(ScenarioError, match=r"different N: \[3, 12\]"):
        _run(f'network.schedule="{_schedule(tmp_path, [(0.0, FIG4), (0.1, small)])}"')
    never = _fig4_variant(tmp_path, "never", silent=(11,))  # agent 12 never hears anyone
    with pytest.raises(ScenarioError, match="never reached"):
        _run(f'network.schedule="{_schedule(tmp_path, [(0.0, never)])}"')
    bad_trace = tmp_path / "bad.csv"
    bad_trace.write_text("t,from,to\n0,1,2\n")
    with pytest.raises(ScenarioError, match="t_send,from,to,delay"):
        _run(f'network.trace="{bad_trace}"')


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_delay_and_loss_on_both_plants_report_delivery_and_ages(plant, tmp_path):
    out = tmp_path / plant
    argv = [
        "run",
        "example2",
        "--plant",
        plant,
        "--set",
        "network.delay=0.005",
        "--set",
        "network.loss=0.1",
        "--duration",
        "4",
        "--no-progress",
        "--no-rrd",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    m = json.loads((out / "metrics.json").read_text())["network"]
    assert m["delivered_fraction"] == pytest.approx(0.9, abs=0.01)
    assert m["mean_message_age_s"] >= 0.005 and m["max_message_age_s"] >= 0.005


def test_quantization_rounds_every_transmitted_value():
    q = 0.01
    res = _run(f"network.quantization={q}")
    z1 = res.signals["z"][:, :, 0]
    y, y0 = res.signals["y"], res.signals["y0"]
    g = res.scenario.graph()
    yq, y0q = q * np.floor(y / q + 0.5), q * np.floor(y0 / q + 0.5)
    expected = (g.degree + g.pinning) * y - yq @ g.adjacency.T - np.outer(y0q, g.pinning)
    np.testing.assert_allclose(z1[1:], expected[1:], atol=1e-12)


def test_a_slower_broadcast_holds_messages_between_broadcasts():
    res = _run("network.period=0.005")
    ages = res.signals["net_link_age"][:, 0]
    np.testing.assert_allclose(ages, (np.arange(ages.size) % 5) * 1e-3, atol=1e-12)


def test_the_recording_shows_link_ages_and_the_edges_up_over_time(tmp_path):
    from arms.recording import read_recording

    out = tmp_path / "rec"
    argv = [
        "run",
        "example2",
        "--plant",
        "analytic",
        "--duration",
        "2",
        "--set",
        "network.link_mtbf=0.5",
        "--set",
        "network.link_mttr=0.1",
        "--set",
        "network.delay=0.002",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(argv) == 0
    ents = read_recording(out / "run.rrd")
    assert ents["/network/links/1_to_2/age"]["rows"] == 200 and ents["/network/links/leader_to_1/age"]["rows"] == 200
    assert ents["/network/delivered_per_sample"]["rows"] == 200
    res = json.loads((out / "metrics.json").read_text())
    assert ents["/graph"]["rows"] > 3  # the set of edges up changes with the failures
    assert res["network"]["delivered_fraction"] < 1.0


def test_each_sample_draws_its_own_losses():
    """Independent losses are independent across samples: with 10 % loss and a 1 ms delay every link
    delivers about 90 % of its packets and none is silent for long (20 lost in a row: p = 1e-20).
    (A sample that reused another's draws lost the same links every time: ages of 0.7 s.)"""
    res = simulate(load_scenario("example2", ["simulation.duration=3.0", *FULL, "network.delay=0.001",
                                              "network.loss=0.1"]), "analytic", progress=False)  # fmt: skip
    sent, arrived = res.signals["net_link_sent"][-1], res.signals["net_link_arrived"][-1]
    followers = np.array([j != 0 for j, _ in res.metrics["network"]["links"]])
    frac = arrived[followers] / sent[followers]
    assert np.all((frac > 0.85) & (frac < 0.95)), frac
    assert res.metrics["network"]["max_message_age_s"] < 0.02
