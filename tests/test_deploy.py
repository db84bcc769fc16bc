"""arms deploy: one process per arm over Zenoh (docs/deploy.md).

The deployed controller is the tested one: in lockstep its tracking metrics equal ``arms run``'s
(to 1e-9; they are bit-identical here) on both plants.  Every process ends with the command, on
exit, SIGTERM and failure; an agent SIGKILLed in real time is named and the run goes on; a
lockstep deployment that loses an agent ends with a clear message; messages from outside a
deployment are dropped and counted.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("zenoh")

from harness import alive  # noqa: E402

import arms  # noqa: E402
from arms.core.abi import LEAD  # noqa: E402
from arms.deploy import DeployError, DeploySettings, deploy  # noqa: E402
from arms.deploy.agent import AgentController  # noqa: E402
from arms.deploy.laws import ACT  # noqa: E402
from arms.deploy.plant import STALLS_LOST, PlantProcess  # noqa: E402
from arms.deploy.transport import HEADER, KIND, RUNTIME, TX_QUEUE, Bus, Log, use_runtime, zenoh_config  # noqa: E402
from arms.loop import Actuator, invert  # noqa: E402
from arms.processes import free_port  # noqa: E402
from arms.recording import read_recording  # noqa: E402
from arms.simulate import prepare  # noqa: E402

METRICS = ("rms_tracking_error_settled", "max_abs_tracking_error_settled", "max_abs_control", "control_energy")
ARMS = [sys.executable, "-m", "arms.cli"]


def _started(out, timeout: float = 180.0) -> list[int]:
    """The agent PIDs of a deployment whose run has begun (its OUT/deployment.json)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return json.loads((out / "deployment.json").read_text())["agent_pids"]
        except (OSError, ValueError):
            time.sleep(0.05)
    raise AssertionError("the deployment did not start")


def _gone(pids, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not any(alive(p) for p in pids if p):
            return True
        time.sleep(0.1)
    return False


# -- the agent's slice of the controller ---------------------------------------------------------
@pytest.mark.parametrize("controller", ["paper", "coop-nn"])
def test_one_agent_slice_steps_as_its_row_of_the_whole(controller):
    """Packing.agent: agent i's controller on an axis of length one computes, bit for bit, what row i
    of the whole controller computes from the same inputs, for several samples: its message, u_d, the
    recorded signals and v = H^I(u_d) (the inverse, after the step in the same compiled law)."""
    from arms.campaigns.league import controller_table
    from arms.scenario import build_scenario

    raw = arms.load("example2", duration=0.05).as_dict()
    raw["controller"] = controller_table(raw["controller"], controller)
    scn = build_scenario(raw)
    prep = prepare(scn, "analytic")
    agents = [AgentController(prep, i) for i in range(prep.n_agents)]
    whole = prep.ctrl
    work = prep.work
    rng = np.random.default_rng(4)
    u_d, v = np.zeros(prep.n_agents), np.zeros(prep.n_agents)
    rec = np.zeros((prep.n_agents, max(prep.built.width, 1)))
    act = Actuator(prep.act.mode, *(x.copy() for x in prep.act[1:]))
    from arms.core.abi import call_broadcast, call_step

    for k in range(1, 31):
        meas = rng.normal(0.0, 0.3, work.meas.shape)
        sent = np.zeros_like(work.sent)
        call_broadcast(whole.broadcast, whole.P, whole.IP, whole.S, meas, sent)
        nbr = np.asarray(prep.network.nbr_index)
        recv = np.ascontiguousarray(sent[nbr])
        lead = np.zeros((prep.n_agents, 3))
        lead[:, LEAD.y0], lead[:, LEAD.y0dot] = np.sin(k * 0.01), np.cos(k * 0.01)
        t = k * scn.simulation.dt
        call_step(whole.step, whole.P, whole.IP, whole.S, t, meas, recv, work.age, work.w, work.b, lead, u_d, rec, 0)
        invert(act, u_d, v)
        for i, a in enumerate(agents):
            msg = a.measure(np.concatenate([meas[i], lead[i, :2] if a.pinned else [0.0, 0.0]]))
            assert np.array_equal(msg, sent[i])
            for s, j in enumerate(a.in_nbrs):
                a.hold(j, k, sent[j])
                assert a.slot[j] == s
            out = a.control(k)
            assert a.u_d[0] == u_d[i], (controller, k, i)
            assert a.v[0] == v[i] == out[ACT.v], (controller, k, i)
            assert np.array_equal(a.rec[0], rec[i])


def test_entry_points_go_by_address_only_with_their_own_signature():
    """The per-sample laws take the entry points by address; one of another signature than its field's is
    refused (called by address it would be undefined behaviour, not numba's typing error)."""
    from arms.deploy.laws import addressed

    prep = prepare(arms.load("example2", duration=0.01), "analytic")
    ok = addressed(prep.ctrl)
    assert isinstance(ok.broadcast, int) and isinstance(ok.step, int) and ok.P is prep.ctrl.P
    with pytest.raises(TypeError, match="step: an entry point of signature"):
        addressed(prep.ctrl._replace(step=prep.ctrl.broadcast))


# -- lockstep equals arms run ----------------------------------------------------------------------
def _intruder(deployment: str, endpoint: str, stop: threading.Event, sent: list) -> None:
    """Messages on the deployment's keys from outside it (another token) until ``stop``."""
    bus = Bus(deployment, token=12345, listen=["tcp/127.0.0.1:0"], connect=[endpoint])
    pubs = [bus.publisher("act", 3), bus.publisher("meas", 2), bus.publisher("msg", 5)]
    try:
        k = 0
        while not stop.is_set():
            for p in pubs:
                bus.send(p, "act", k, 3, np.full(40, 1e6))
                sent[0] += 1
            k += 1
            time.sleep(0.01)
    finally:
        bus.close()


@pytest.fixture(scope="module")
def lockstep_analytic():
    scn = arms.load("example2", duration=2)
    port = free_port()
    name = f"test-{os.getpid()}"
    stop, sent = threading.Event(), [0]
    th = threading.Thread(target=_intruder, args=(name, f"tcp/127.0.0.1:{port}", stop, sent), daemon=True)
    settings = DeploySettings(mode="lockstep", deployment=name, listen=(f"tcp/127.0.0.1:{port}",))
    th.start()
    try:
        res = deploy(scn, "analytic", settings)
    finally:
        stop.set()
        th.join(timeout=10)
    return scn, res, sent[0]


@pytest.mark.parametrize("plant", ["analytic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_lockstep_equals_arms_run(plant, lockstep_analytic):
    """`arms deploy example2 --mode lockstep --duration 2` gives `arms run`'s tracking metrics (to 1e-9;
    bit-identical signals) on both plants, and leaves no process behind."""
    if plant == "analytic":
        scn, res, _ = lockstep_analytic
    else:
        scn = arms.load("example2", duration=2)
        res = deploy(scn, plant, DeploySettings(mode="lockstep"))
    ref = arms.run(scn, plant)
    assert res.status == "completed", res.message
    assert res.metrics["steps"] == ref.metrics["steps"] == 2000
    for key in METRICS:
        assert abs(res.metrics[key] - ref.metrics[key]) <= 1e-9, key
    for sig in ("y", "u_d", "v", "u", "applied"):
        assert np.array_equal(res[sig], ref[sig]), sig
    d = res.metrics["deployment"]
    assert d["processes"] == 13 and d["deadline_misses"] == [0] * 12 and d["dead_agents"] == []
    assert d["samples_per_s"] > 0 and d["agent_files"] == 12
    assert _gone(d["agent_pids"]), "an agent process outlived its deployment"


@pytest.mark.parametrize(
    "bound", ["bounds.max_abs_state=0.6", pytest.param("bounds.max_abs_control=300", marks=pytest.mark.slow)]
)
def test_a_deployment_diverges_where_arms_run_does(bound):
    """A value beyond its bound stops the deployment at the sample, agent and signal where it stops
    `arms run`, with the same value and reason (the loop's order of checks, arms run's description)."""
    scn = arms.load("example2", bound, duration=0.05)
    ref = arms.run(scn, "analytic")
    res = deploy(scn, "analytic", DeploySettings(mode="lockstep"))
    assert ref.status == res.status == "diverged"
    assert res.failure == ref.failure
    assert res.metrics["steps"] == ref.metrics["steps"]
    assert _gone(res.metrics["deployment"]["agent_pids"])


def test_foreign_messages_are_dropped_and_counted(lockstep_analytic):
    """Messages on the deployment's namespace with another token reach it (counted) and change nothing
    (the metrics equal arms run's above)."""
    _, res, sent = lockstep_analytic
    assert sent > 0
    assert res.metrics["deployment"]["foreign_messages"] > 0
    assert res.metrics["deployment"]["foreign_messages"] <= 3 * sent  # counted where they land, not invented


# -- real time -----------------------------------------------------------------------------------
def test_realtime_sigkilled_agent_is_named_and_the_run_completes(tmp_path):
    """Real time at rate 0.1: an agent SIGKILLed mid-run; the run completes, names it and the time,
    holds its arm's torque at zero; latency.json and a trace arms run replays are written; nothing is
    left running."""
    out = tmp_path / "rt"
    cmd = [*ARMS, "deploy", "example2", "--plant", "analytic", "--mode", "realtime", "--rate", "0.1"]
    cmd += ["--duration", "0.5", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    victim = _started(out)[4]
    time.sleep(2.5)  # the run is under way (5 s of wall time at rate 0.1)
    os.kill(victim, signal.SIGKILL)
    text, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, text
    m = json.loads((out / "metrics.json").read_text())
    d = m["deployment"]
    assert m["status"] == "completed" and m["steps"] == 500
    assert [x["agent"] for x in d["dead_agents"]] == [5]
    t_dead = d["dead_agents"][0]["time"]
    assert 0.0 < t_dead < 0.5 and f"agent 5 died at t = {t_dead:.4f} s" in text
    sig = np.load(out / "signals.npz")
    after = sig["time"] > t_dead + 0.01
    assert np.all(sig["u"][after, 4] == 0.0)  # its torque held at zero
    assert np.any(sig["u"][after][:, [0, 1, 2, 3]] != 0.0)
    lat = json.loads((out / "latency.json").read_text())
    assert lat["overall"]["n"] > 0 and lat["overall"]["p50"] > 0 and lat["overall"]["p99"] >= lat["overall"]["p50"]
    assert len(lat["deadline_misses_per_agent"]) == 12
    with open(out / "trace.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and {"t_send", "from", "to", "delay"} <= set(rows[0])
    assert (out / "report.md").exists() and (out / "replay" / "metrics.json").exists()
    report = (out / "report.md").read_text()
    assert "replayed" in report and "Over the 11 arms whose controller lived to the end" in report
    ents = read_recording(out / "run.rrd")  # the per-link latency is in the recording too
    links = [e for e in ents if "network/latency/" in e]
    assert any(e.endswith("/plant_to_1") for e in links) and any(e.endswith("_to_plant") for e in links)
    assert _gone(d["agent_pids"])


# -- faults ------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_lockstep_with_a_dead_agent_ends_with_a_clear_message(tmp_path):
    """Lockstep cannot go on without an agent: exit 4, the agent named, the run so far written, no hang."""
    out = tmp_path / "ls"
    cmd = [*ARMS, "deploy", "example2", "--plant", "analytic", "--duration", "60", "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--no-progress", "--no-rrd"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    victim = _started(out)[7]
    time.sleep(1.0)
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 4, err
    assert "deployment failed" in err and "agent 8" in err and "lockstep" in err
    m = json.loads((out / "metrics.json").read_text())
    assert 0 < m["steps"] < 60000
    assert _gone(m["deployment"]["agent_pids"])


@pytest.mark.slow
def test_lockstep_with_a_stopped_agent_ends_with_a_clear_message(tmp_path):
    """An agent alive but silent (SIGSTOP): lockstep gives up after STALLS_LOST stall timeouts with a
    DeployError naming the sample and the agent, instead of waiting for ever; nothing is left running."""
    out = tmp_path / "stop"
    scn = arms.load("example2", duration=60)
    box: dict = {}

    def go():
        try:
            deploy(scn, "analytic", DeploySettings(stall_timeout=0.3), out=out, record=False)
        except DeployError as exc:
            box["error"] = str(exc)

    th = threading.Thread(target=go)
    th.start()
    kids = _started(out)
    time.sleep(0.5)
    os.kill(kids[2], signal.SIGSTOP)
    try:
        th.join(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):  # ended by the deployment already
            os.kill(kids[2], signal.SIGCONT)
    assert not th.is_alive()
    err = box.get("error", "")
    assert "no control of sample" in err, box
    listed = set(json.loads(err.split("from agents ")[1].split(" for ")[0]))
    idx, w = scn.graph().neighbours  # agent 3 itself, and those of its out-neighbours waiting for its message
    out_nbrs = {i + 1 for i in range(idx.shape[0]) for s in range(idx.shape[1]) if w[i, s] > 0 and idx[i, s] == 2}
    assert 3 in listed and listed <= {3} | out_nbrs, (listed, out_nbrs)
    assert f"{STALLS_LOST * 0.3:g} s" in box["error"]
    assert _gone(kids)


def test_sigterm_ends_every_process_of_a_deployment(tmp_path):
    """SIGTERM to `arms deploy`: exit 130, every agent process ended (by PID)."""
    out = tmp_path / "term"
    cmd = [*ARMS, "deploy", "example2", "--plant", "analytic", "--duration", "60", "--out", str(out), "--no-rrd"]
    proc = subprocess.Popen([*cmd, "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    kids = _started(out)
    assert len(kids) == 12 and all(alive(p) for p in kids)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert _gone(kids)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "network.delay=0.002"], ["network.model", "Zenoh itself"]),
        (["--set", "attack.kind=bias", "--set", "attack.agents=[3]", "--set", "attack.magnitude=0.5"], ["[attack]"]),
        (["--mode", "realtime", "--rate", "0"], ["--rate"]),
        (["--mode", "fast"], ["--mode"]),
        (["--mode", "realtime", "--deadline", "1.5"], ["--deadline"]),
        (["--zenoh-runtime", "(bad"], ["Zenoh could not start", "ZENOH_RUNTIME = '(bad'"]),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, words, tmp_path):
    cmd = [*ARMS, "deploy", "example2", "--duration", "0.01", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert all(w in r.stderr for w in words), r.stderr


def test_messages_sent_and_never_received_are_found_from_the_logs():
    """A message agent j sent (it took that sample's measurement) that its out-neighbour never logged is
    lost, and is replayed as lost; the last sample's messages are not counted (the run may stop first)."""
    M, G = KIND["meas"], KIND["msg"]
    # agent 1 (0-based 0) hears agent 2 (0-based 1); agent 2 hears nobody
    net = SimpleNamespace(nbr_index=np.array([[1], [0]]), nbr_count=np.array([1, 0]))
    fake = SimpleNamespace(prep=SimpleNamespace(network=net))
    log1, log2 = Log(6), Log(6)
    for k in range(4):
        log1.add(M, k, -1, 0, 1, k)
        log2.add(M, k, -1, 0, 1, k)
    for k in (0, 2):  # agent 2's messages of samples 1 and 3 never reached agent 1
        log1.add(G, k, 1, 0, 1, k)
    assert log1.rows().shape == (6, 6)
    lost = PlantProcess._lost(fake, {1: log1.rows(), 2: log2.rows()})
    assert lost == {(2, 1): [1]}  # sample 3 is the last: left out


def test_zenoh_configuration_of_a_deployment():
    """Peer mode, no multicast, the deep transmission queue (transport.TX_QUEUE), the user's additions;
    ZENOH_RUNTIME set once and never over the environment's."""
    c = zenoh_config(["tcp/127.0.0.1:0"], [], {"transport/link/tx/lease": 12000})
    assert json.loads(c.get_json("mode")) == "peer"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("transport/link/tx/queue/size/data")) == TX_QUEUE["transport/link/tx/queue/size/data"]
    assert json.loads(c.get_json("transport/link/tx/lease")) == 12000
    saved = os.environ.pop("ZENOH_RUNTIME", None)
    try:
        use_runtime(RUNTIME)
        assert os.environ["ZENOH_RUNTIME"] == RUNTIME
        use_runtime("(app: (worker_threads: 2))")  # the first one set stays
        assert os.environ["ZENOH_RUNTIME"] == RUNTIME
    finally:
        os.environ.pop("ZENOH_RUNTIME", None)
        if saved is not None:
            os.environ["ZENOH_RUNTIME"] = saved


def test_message_format_round_trips():
    """The header packs the token, sample, sender, kind and time; values follow as float64."""
    raw = HEADER.pack(7, 12, 3, KIND["msg"], 99) + np.array([1.5, -2.0]).tobytes()
    tok, k, sender, kind, t = HEADER.unpack_from(raw)
    assert (tok, k, sender, kind, t) == (7, 12, 3, KIND["msg"], 99)
    assert np.array_equal(np.frombuffer(raw, np.float64, offset=HEADER.size), [1.5, -2.0])


# -- isolation and the recipe for several machines (slow) --------------------------------------------
@pytest.mark.slow
def test_two_lockstep_deployments_at_once_each_equal_their_solo_run():
    scns = [arms.load("example2", duration=0.5, seed=s) for s in (1, 2)]
    results = [None, None]

    def go(j):
        results[j] = deploy(scns[j], "analytic", DeploySettings(mode="lockstep"))

    threads = [threading.Thread(target=go, args=(j,)) for j in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=600)
    for scn, res in zip(scns, results, strict=True):
        ref = arms.run(scn, "analytic")
        assert np.array_equal(res["y"], ref["y"])
        assert res.metrics["deployment"]["foreign_messages"] == 0


@pytest.mark.slow
def test_external_agents_recipe(tmp_path):
    """docs/deploy.md's recipe on one machine: the plant with --agents external, the agents started by
    hand from its spec.json; the metrics equal arms run's."""
    out = tmp_path / "ext"
    port = free_port()
    cmd = [*ARMS, "deploy", "example2", "--plant", "analytic", "--duration", "0.5", "--agents", "external"]
    cmd += ["--zenoh-listen", f"tcp/127.0.0.1:{port}", "--out", str(out), "--no-progress", "--no-rrd"]
    plant = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "spec.json").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    agents = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "arms.deploy.agent",
                str(out / "spec.json"),
                str(i),
                "--zenoh-connect",
                f"tcp/127.0.0.1:{port}",
            ]
        )  # fmt: skip
        for i in range(12)
    ]
    try:
        text, err = plant.communicate(timeout=300)
        assert plant.returncode == 0, err
        for a in agents:
            assert a.wait(timeout=30) == 0
    finally:
        for a in agents:
            if a.poll() is None:
                a.kill()
    m = json.loads((out / "metrics.json").read_text())
    ref = arms.run(arms.load("example2", duration=0.5), "analytic")
    for key in METRICS:
        assert abs(m[key] - ref.metrics[key]) <= 1e-9


def test_deploy_error_is_raised_by_the_api_when_agents_cannot_connect(tmp_path):
    """Agents that never come (external, none started): after the connect timeout, a DeployError naming
    them all, the spec the agents would need and the (empty) run written; without --out, the external
    agents' spec has nowhere to go: a ScenarioError before anything starts."""
    scn = arms.load("example2", duration=0.01)
    settings = DeploySettings(mode="lockstep", agents="external", connect_timeout=1.0)
    with pytest.raises(arms.ScenarioError, match="needs --out"):
        deploy(scn, "analytic", settings)
    with pytest.raises(
        DeployError, match=r"agents \[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12\] did not connect within 1 s"
    ):
        deploy(scn, "analytic", settings, out=tmp_path / "ext")
    assert (tmp_path / "ext" / "spec.json").exists()
    assert json.loads((tmp_path / "ext" / "metrics.json").read_text())["steps"] == 0


# -- TLS (docs/deploy.md's recipe for several machines, on one) ----------------------------------------
def _certificates(folder, cn: str = "arms-test-ca"):
    """A CA of its own and a certificate it signs for localhost and 127.0.0.1 (openssl): (ca, key, cert)."""
    folder.mkdir(parents=True)
    run = lambda *a: subprocess.run(["openssl", *a], cwd=folder, check=True, capture_output=True)  # noqa: E731
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
        "-subj", f"/CN={cn}")  # fmt: skip
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr", "-subj", "/CN=localhost")
    (folder / "ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
    run("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out",
        "node.pem", "-days", "2", "-extfile", "ext")  # fmt: skip
    return folder / "ca.pem", folder / "node.key", folder / "node.pem"


def _tls(ca, key, cert) -> dict:
    return {
        "transport/link/tls/root_ca_certificate": str(ca),
        "transport/link/tls/listen_private_key": str(key),
        "transport/link/tls/listen_certificate": str(cert),
    }


@pytest.mark.slow
@pytest.mark.skipif(not shutil.which("openssl"), reason="openssl makes the test certificates")
def test_a_deployment_over_tls_equals_arms_run_and_an_untrusted_certificate_never_connects(tmp_path):
    """The recipe's TLS: the plant listens on tls/..., the agents then listen in TLS too (every link
    encrypted), and lockstep still gives arms run's metrics; with a root CA that did not sign the
    certificates, no agent connects (the certificates are checked, not merely carried)."""
    from arms.deploy import agent_listen

    assert agent_listen("tls/127.0.0.1:7447") == "tls/127.0.0.1:0"
    assert agent_listen("tcp/10.0.0.2:7447") == "tcp/127.0.0.1:0"
    ca, key, cert = _certificates(tmp_path / "pki")
    scn = arms.load("example2", duration=0.1)
    tls = DeploySettings(mode="lockstep", listen=(f"tls/127.0.0.1:{free_port()}",), zenoh=_tls(ca, key, cert))
    res = deploy(scn, "analytic", tls)
    ref = arms.run(scn, "analytic")
    assert res.status == "completed", res.message
    for k in METRICS:
        assert abs(res.metrics[k] - ref.metrics[k]) <= 1e-9, k
    other, _, _ = _certificates(tmp_path / "other", cn="another-ca")
    bad = DeploySettings(mode="lockstep", listen=(f"tls/127.0.0.1:{free_port()}",), zenoh=_tls(other, key, cert),
                         connect_timeout=8.0)  # fmt: skip
    with pytest.raises(DeployError, match="did not connect within 8 s"):
        deploy(scn, "analytic", bad, out=tmp_path / "untrusted")
    pids = json.loads((tmp_path / "untrusted" / "metrics.json").read_text())["deployment"]["agent_pids"]
    assert len(pids) == 12 and _gone(pids), "an agent process outlived its deployment"
