"""Event-triggered messages (network.trigger): the rules of a trigger checked against what it must do
(heartbeat, least interval, the first message), the counts of metrics.json against the recorded
events, and the documented setting of docs/event-triggered.md on both plants."""

import numpy as np
import pytest

import arms


def test_a_trigger_that_never_fires_sends_only_its_heartbeat():
    """A threshold no deviation reaches: each follower sends at t = 0 and then every heartbeat exactly."""
    res = arms.run("example2", "analytic", duration=2.0, network__trigger="fixed", network__trigger_threshold=1e9,
                   network__trigger_max_interval=0.05, simulation__store_every=1)  # fmt: skip
    net = res.metrics["network"]
    sent = res["net_agent_sent"]
    K, N = sent.shape
    expect = np.zeros(K)
    expect[::50] = 1.0
    np.testing.assert_array_equal(sent, np.repeat(expect[:, None], N, axis=1))
    assert net["send_fraction"] == pytest.approx(expect.sum() / K)
    assert net["inter_event_min_s"] == pytest.approx(0.05) and net["inter_event_median_s"] == pytest.approx(0.05)
    np.testing.assert_allclose(net["messages_per_agent_per_s"], expect.sum() / 2.0)
    # the held messages age up to the heartbeat, and the receivers know it
    assert net["max_message_age_s"] == pytest.approx(0.049)


def test_the_least_interval_holds_and_the_counts_are_the_recorded_events():
    res = arms.run("example2", "analytic", duration=3.0, network__trigger="fixed", network__trigger_threshold=1e-4,
                   network__trigger_min_interval=0.004, simulation__store_every=1)  # fmt: skip
    sent = res["net_agent_sent"]
    net = res.metrics["network"]
    for i in range(sent.shape[1]):
        ks = np.flatnonzero(sent[:, i])
        assert ks[0] == 0 and np.diff(ks).min() >= 4
    gaps = np.concatenate([np.diff(np.flatnonzero(sent[:, i])) for i in range(sent.shape[1])])
    assert net["inter_event_min_s"] == pytest.approx(gaps.min() * 1e-3)
    assert net["inter_event_median_s"] == pytest.approx(np.sort(gaps)[(gaps.size - 1) // 2] * 1e-3, abs=1e-3)
    assert net["send_fraction"] == pytest.approx(sent.mean())
    np.testing.assert_allclose(net["messages_per_agent_per_s"], sent.sum(axis=0) / 3.0)
    # every link of a sender carries exactly its events
    links = res.metrics["network"]["links"]
    total = res["net_link_sent"][-1]
    for ln, (j, _) in enumerate(links):
        if j:  # a follower's link: its events after t = 0 (the first message is not a packet)
            assert total[ln] == sent[1:, j - 1].sum()


def test_the_recording_shows_each_arms_messages_so_far(tmp_path):
    """network/messages_sent in run.rrd: per arm, its events since t = 0 at each logged sample,
    counted over every sample (a logged sample every 7th, across the loop's chunks of 2000)."""
    from rerun.chunk import RrdReader

    res = arms.run("example2", "analytic", duration=5.0, record=True, figures=False, out=tmp_path,
                   network__trigger="relative", network__trigger_sigma=0.05, network__trigger_floor=1e-3,
                   recording__every=7, simulation__store_every=1)  # fmt: skip
    sent = res["net_agent_sent"]
    expect = np.cumsum(sent, axis=0)[::7]
    times, rows = [], []
    for ch in RrdReader(str(tmp_path / "run.rrd")).stream():
        if str(ch.entity_path) == "/network/messages_sent" and not ch.is_static:
            rb = ch.to_record_batch()
            rows += rb.column("Scalars:scalars").to_pylist()
            times += rb.column("sim_time").cast("int64").to_pylist()
    got = np.array(rows)[np.argsort(times, kind="stable")]
    assert got.shape == expect.shape == (len(range(0, 5000, 7)), 12)
    np.testing.assert_array_equal(got, expect)
    assert 0 < got[-1].min() < got[-1].max() < 5000  # the trigger sends some, not all, and not alike
    assert "messages sent per arm" in " ".join(_view_names(tmp_path / "run.rrd"))


def _view_names(path):
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    names = []
    for ch in reader.stream(store=reader.blueprints()[0]):
        rb = ch.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names += [str(v) for v in rb.column("ViewBlueprint:display_name").to_pylist()]
    return names


def test_no_trigger_is_the_network_as_before():
    plain = arms.run("example2", "analytic", duration=1.0, network__delay=0.002)
    none = arms.run("example2", "analytic", duration=1.0, network__delay=0.002, network__trigger="none")
    assert plain.metrics["rms_tracking_error_settled"] == none.metrics["rms_tracking_error_settled"]
    assert plain.metrics["network"]["send_fraction"] == 1.0


@pytest.mark.parametrize(
    "sets, says",
    [
        ({"network__trigger": "fixed"}, "trigger_threshold > 0"),
        ({"network__trigger": "relative"}, "trigger_sigma > 0 or trigger_floor > 0"),
        ({"network__trigger": "switching", "network__trigger_threshold": 0.1, "network__trigger_sigma": 0.1},
         "trigger_switch > 0"),
        ({"network__trigger": "fixed", "network__trigger_threshold": 0.1, "network__trigger_reference": "predicted"},
         "needs predictor = 'linear'"),
        ({"network__trigger_min_interval": 0.1, "network__trigger_max_interval": 0.05}, "heartbeat"),
    ],
)  # fmt: skip
def test_a_trigger_without_its_parameters_is_one_line(sets, says):
    with pytest.raises(arms.ScenarioError, match=says):
        arms.load("example2", **sets)


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
def test_the_documented_setting_sends_a_fifth_at_most_and_tracks(plant):
    """docs/event-triggered.md's setting: at most 20 % of the samples' messages, settled RMS <= 0.02 rad."""
    res = arms.run("example2", plant, network__trigger="fixed", network__trigger_threshold=0.02,
                   network__predictor="linear", network__trigger_reference="predicted")  # fmt: skip
    net = res.metrics["network"]
    assert res.success and net["send_fraction"] <= 0.2 and res.metrics["rms_tracking_error_settled"] <= 0.02
