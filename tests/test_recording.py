"""Rerun recordings: read run.rrd back and check its contents; render it headless."""

import ctypes.util
import glob
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from arms.cli import main
from arms.recording import read_recording

RERUN = str(Path(sys.executable).parent / "rerun") if (Path(sys.executable).parent / "rerun").exists() else "rerun"


@pytest.fixture(scope="module")
def ex2_rrd(tmp_path_factory):
    out = tmp_path_factory.mktemp("rrd2")
    assert (
        main(["run", "example2", "--duration", "2", "--set", "recording.every=4", "--out", str(out), "--no-progress"])
        == 0
    )
    return out / "run.rrd"


def _expected_rows(steps, every):
    return len(range(0, steps, every))


def test_entity_paths_rows_and_transforms(ex2_rrd):
    ents = read_recording(ex2_rrd)
    for p in ("/params", "/metrics", "/graph", "/graph/weights", "/leader/y0"):
        assert p in ents, p
    assert ents["/params"]["static"] and ents["/metrics"]["static"]
    assert {"GraphNodes:node_ids", "GraphEdges:edges"} <= ents["/graph"]["components"]
    rows = _expected_rows(2000, 4)
    assert ents["/leader/y0"]["rows"] == rows
    for i in range(1, 13):
        nn = f"{i:02d}"
        assert ents[f"/tracking_error/{nn}"]["rows"] == rows
        for s in ("y", "z1", "u_d", "v", "u", "theta", "Delta1", "M1_norm", "observer_error", "W_norm"):
            assert ents[f"/arms/{nn}/{s}"]["rows"] == rows, (nn, s)
        base, link = f"/world/arm{nn}/base", f"/world/arm{nn}/base/link"
        assert ents[base]["static"] and "Transform3D:translation" in ents[base]["components"]
        assert ents[link]["rows"] == rows and "Transform3D:quaternion" in ents[link]["components"]
        assert ents[f"{link}/link_visual"]["rows"] == rows  # colour by tracking error
        assert "Capsules3D:lengths" in ents[f"{link}/link_visual"]["components"]


def test_blueprint_is_embedded(ex2_rrd):
    from rerun.chunk import RrdReader

    reader = RrdReader(str(ex2_rrd))
    bps = reader.blueprints()
    assert len(bps) == 1
    names, classes = set(), set()
    for ch in reader.stream(store=bps[0]):
        rb = ch.to_record_batch()
        for f, found in (("ViewBlueprint:display_name", names), ("ViewBlueprint:class_identifier", classes)):
            if f in rb.schema.names:
                for v in rb.column(f).to_pylist():
                    found.update(v if isinstance(v, list) else [v])
    for view in (
        "arms in 3D",
        "tracking error y_i − y0, all arms",
        "tracking error, settled window [1, 2] s",
        "communication graph",
        "arm 1",
        "arm 12",
    ):
        assert any(n == view or n.startswith(view + " ") or n.startswith(view + ",") for n in names), (view, names)
    assert {"3D", "TimeSeries", "Graph", "TextDocument"} <= classes


def test_rrd_verify_passes(ex2_rrd):
    r = subprocess.run([RERUN, "rrd", "verify", str(ex2_rrd)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_analytic_plant_and_compare_recordings(tmp_path):
    assert (
        main(
            [
                "run",
                "example2",
                "--plant",
                "analytic",
                "--duration",
                "0.5",
                "--out",
                str(tmp_path / "a"),
                "--no-progress",
            ]
        )
        == 0
    )
    ents = read_recording(tmp_path / "a" / "run.rrd")
    assert all(ents[f"/world/arm{i:02d}/base/link"]["rows"] == 50 for i in range(1, 13))
    assert main(["compare", "example2", "--duration", "0.5", "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    ents = read_recording(tmp_path / "c" / "run.rrd")
    for root in ("analytic", "mujoco"):
        assert ents[f"/{root}/tracking_error/07"]["rows"] == 50
        assert ents[f"/{root}/world/arm12/base/link"]["rows"] == 50
        assert f"/{root}/metrics" in ents


def test_no_rrd_and_custom_path_and_example1(tmp_path):
    assert (
        main(["run", "example2", "--duration", "0.2", "--no-rrd", "--out", str(tmp_path / "n"), "--no-progress"]) == 0
    )
    assert not (tmp_path / "n" / "run.rrd").exists()
    custom = tmp_path / "elsewhere" / "x.rrd"
    assert (
        main(
            [
                "run",
                "example1",
                "--duration",
                "0.2",
                "--rrd",
                str(custom),
                "--out",
                str(tmp_path / "e1"),
                "--no-progress",
            ]
        )
        == 0
    )
    ents = read_recording(custom)
    assert ents["/arms/01/observer_error"]["rows"] == 20
    assert not any(e.startswith("/world") for e in ents)  # Example 1 has no arms to draw


def _vulkan_available() -> str | None:
    if ctypes.util.find_library("vulkan") is None:
        return "libvulkan is not installed (apt-get install libvulkan1 mesa-vulkan-drivers)"
    if not glob.glob("/usr/share/vulkan/icd.d/*.json"):
        return "no Vulkan driver (apt-get install mesa-vulkan-drivers)"
    if shutil.which(RERUN) is None and not Path(RERUN).exists():
        return "the rerun viewer executable is missing"
    return None


def test_headless_viewer_screenshot_is_not_blank(ex2_rrd, tmp_path):
    reason = _vulkan_available()
    if reason:
        pytest.skip(reason)
    import matplotlib.image as mpimg

    shot = tmp_path / "shot.png"
    assert main(["screenshot", str(ex2_rrd), "--out", str(shot)]) == 0
    img = mpimg.imread(shot)[..., :3]
    h, w, _ = img.shape
    assert (h, w) == (900, 1600)
    assert img.std() > 0.05
    # 3D view: top-left; per-arm plots: top-right (the blueprint's layout)
    view3d = img[int(0.06 * h) : int(0.42 * h), int(0.01 * w) : int(0.39 * w)]
    plots = img[int(0.06 * h) : int(0.75 * h), int(0.42 * w) : int(0.99 * w)]
    for region in (view3d, plots):
        assert region.std() > 0.02
        assert len(np.unique((region * 255).astype(int).reshape(-1, 3), axis=0)) > 50
    # the arms fill the 3D view: their green links (|y_i - y0| small) spread over most of its width
    green = (view3d[..., 1] > 0.5) & (view3d[..., 0] < 0.5 * view3d[..., 1]) & (view3d[..., 2] < 0.5 * view3d[..., 1])
    cols = np.flatnonzero(green.any(axis=0))
    assert cols.size and (cols.max() - cols.min()) > 0.5 * view3d.shape[1], (cols.min(), cols.max())
    from scipy import ndimage

    labels, n = ndimage.label(ndimage.binary_dilation(green, iterations=1))
    sizes = np.bincount(labels.ravel())[1:]
    assert (sizes >= 20).sum() >= 10, sorted(sizes)  # (nearly) every one of the 12 links is seen apart


def _view_names(path) -> set[str]:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    names: set[str] = set()
    for ch in reader.stream(store=reader.blueprints()[0]):
        rb = ch.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            for v in rb.column("ViewBlueprint:display_name").to_pylist():
                names.update(v if isinstance(v, list) else [v])
    return names


def test_beyond_the_detail_arms_every_signal_is_one_entity_of_all_arms(tmp_path):
    # detail_agents = 4 of 12: arms 1-4 keep their entities, views and geometry; every arm's
    # tracking error (and y, u_d, v, u, θ) is in one entity per signal, which the error views show
    out = tmp_path / "p"
    assert (
        main(
            [
                "run",
                "example2",
                "--duration",
                "1",
                "--set",
                "recording.detail_agents=4",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    ents = read_recording(out / "run.rrd")
    rows = 100
    for nn in ("01", "04"):
        assert ents[f"/arms/{nn}/y"]["rows"] == rows and ents[f"/tracking_error/{nn}"]["rows"] == rows
        assert ents[f"/world/arm{nn}/base/link"]["rows"] == rows
    assert "/arms/05/y" not in ents and "/tracking_error/05" not in ents and "/world/arm05/base" not in ents
    for name in ("tracking_error", "y", "u_d", "v", "u", "theta"):
        assert ents[f"/all_arms/{name}"]["rows"] == rows, name
    assert ents["/world/other_arms/links"]["rows"] == rows
    assert "Arrows3D:vectors" in ents["/world/other_arms/links"]["components"]
    assert ents["/world/other_arms/bases"]["static"]
    # twelve values per row: one per arm
    from rerun.chunk import RrdReader

    counts = set()
    for ch in RrdReader(str(out / "run.rrd")).stream():
        if str(ch.entity_path) == "/all_arms/tracking_error" and not ch.is_static:
            col = ch.to_record_batch().column("Scalars:scalars").to_pylist()
            counts.update(len(v) for v in col)
    assert counts == {12}
    names = _view_names(out / "run.rrd")
    assert "tracking error y_i − y0, all 12 arms, whole run" in names
    assert {"arm 1", "arm 4"} <= names and "arm 5" not in names


def test_packed_arrows_point_from_the_hinge_to_the_tip():
    # the arrows of the packed arms are the links: hinge to tip, length L, turned by q about y
    import numpy as np

    from arms.description import _arm_spec, describe_arms
    from arms.recording import _link_arrows
    from arms.scenario import load_scenario

    scn = load_scenario("example2")
    arms_ = describe_arms(**_arm_spec(scn, 12, 0.0, 2))
    q = np.array([[0.0, np.pi / 2, -np.pi / 2, np.pi] + [0.3] * 8])
    origins, vec = _link_arrows(arms_, q[:, 2:], 2)
    L = scn.arm.link_length
    np.testing.assert_allclose(np.linalg.norm(vec, axis=-1), L, rtol=1e-12)
    # q = 0 hangs straight down; the arrows start at the hinges (base position + link offset)
    origins0, vec0 = _link_arrows(arms_, np.zeros((1, 10)), 2)
    np.testing.assert_allclose(vec0[0], np.tile([0.0, 0.0, -L], (10, 1)), atol=1e-12)
    np.testing.assert_allclose(origins0[0], arms_["base_pos"][2:] + arms_["link_pos"][2:], atol=1e-12)
    # against MuJoCo's own kinematics of the link body for arm 3 at q = -π/2
    import mujoco

    from arms.scene import arm_name, build_scene

    m = build_scene(12)
    d = mujoco.MjData(m)
    d.qpos[m.joint(arm_name("hinge", 3, 12)).qposadr[0]] = -np.pi / 2
    mujoco.mj_kinematics(m, d)
    body = m.body(arm_name("link", 3, 12)).id
    tip = d.xpos[body] + d.xmat[body].reshape(3, 3) @ np.array([0.0, 0.0, -L])
    np.testing.assert_allclose(origins[0, 0] + vec[0, 0], tip, atol=1e-12)


@pytest.mark.parametrize("n", [12, 100])
def test_arm_frames_beyond_the_detail_arms_match_the_full_scene(n):
    # describe_arms compiles only the detail arms and continues their row: the frames of every arm
    # must be those of the scene compiled for all n (MuJoCo's own kinematics)
    import mujoco
    import numpy as np

    from arms.description import describe_arms
    from arms.scene import arm_name, build_scene

    short = describe_arms(n, 1.0, 0.3, 0.2, 9.8, 0.4, 0.0, 4)
    m = build_scene(n, J=1.0, K=0.3, g=9.8, w=0.2, link_length=0.4)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for i in range(n):
        base = m.body(arm_name("base", i + 1, n)).id
        link = m.body(arm_name("link", i + 1, n)).id
        np.testing.assert_allclose(short["base_pos"][i], d.xpos[base], atol=1e-12, err_msg=str(i))
        np.testing.assert_allclose(short["base_quat"][i], d.xquat[base], atol=1e-12)
        np.testing.assert_allclose(short["link_pos"][i], m.body_pos[link], atol=1e-12)
        np.testing.assert_allclose(short["axes"][i], m.joint(arm_name("hinge", i + 1, n)).axis, atol=1e-12)
    assert len(short["geoms"]) == 4


def test_the_graph_view_is_legible(ex2_rrd):
    """The leader is labelled and leftmost, and no two nodes overlap (radius 14)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(ex2_rrd))
    nodes = None
    for ch in reader.stream():
        rb = ch.to_record_batch()
        if "GraphNodes:labels" in rb.schema.names:
            nodes = rb
    labels = nodes.column("GraphNodes:labels").to_pylist()[0]
    pos = np.array(nodes.column("GraphNodes:positions").to_pylist()[0])
    radii = nodes.column("GraphNodes:radii").to_pylist()[0]
    assert labels[0] == "leader" and labels[1:] == [f"agent {i}" for i in range(1, 13)]
    assert pos[0, 0] < pos[1:, 0].min()
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(len(pos)) * 1e9
    assert d.min() > 2 * max(radii)
