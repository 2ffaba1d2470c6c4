"""Viewer: the replay page renders the scene in headless Chromium and draws the obstacles; replay rules;
the live server."""

import base64
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from browser import colour_pixels, screenshot
from sydebo import viz
from sydebo.kinematics import frame_pose
from sydebo.scenes import load_scene
from sydebo.trajectory import RunData, Segment

REPO = Path(__file__).resolve().parent.parent
Q0 = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 1.0, 0.0])
Q1 = np.array([0.8, 0.0, 0.0, -1.2, 0.0, 1.0, 0.0])


def moving_segment(q0, q1, t0, duration, action="(move iiwa a b)", n=40, **kwargs):
    t = t0 + np.linspace(0.0, duration, n + 1)
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    blend = 3 * s**2 - 2 * s**3
    q = q0 + (q1 - q0) * blend
    qd = (q1 - q0) * (6 * s - 6 * s**2) / duration
    return Segment(action, t, q, qd, np.zeros((n, 7)), **kwargs)


def test_replay_html_renders_the_scene(tmp_path):
    scene = load_scene("clutter")
    run = RunData([moving_segment(Q0, Q1, 0.0, 2.0)], scene="clutter")
    page = viz.write_replay_html(run, scene, tmp_path / "replay.html", viz.ReplayConfig(play=False))
    html = page.read_text()
    assert "MeshCat.Viewer" in html and "http://" not in html.split("<script>")[0]
    image = screenshot(page, tmp_path / "replay.png")
    counts = colour_pixels(image)
    # negative control: the same viewer with nothing in it shows only the background
    empty = viz.OfflineWindow()
    (tmp_path / "empty.html").write_text(empty.static_html())
    background = colour_pixels(screenshot(tmp_path / "empty.html", tmp_path / "empty.png"))
    assert max(background.values()) < 100, background  # (the grid and the controls' text)
    assert counts["orange"] > 500 and counts["red"] > 50 and counts["brown"] > 5000, counts


def test_conveyor_scene_page(tmp_path):
    scene = load_scene("conveyor")
    page = viz.write_scene_html(scene, tmp_path / "scene.html", q=Q0)
    counts = colour_pixels(screenshot(page, tmp_path / "scene.png"))
    assert counts["orange"] > 500 and counts["red"] > 20, counts


def test_replay_draws_the_obstacles(pillar_scene, tmp_path):
    """The page's drawing commands put each obstacle in the scene as a box of its size at its pose."""
    import umsgpack

    (pillar,) = pillar_scene.obstacles
    run = RunData([moving_segment(Q0, Q1, 0.0, 1.0)])
    page = viz.write_replay_html(run, pillar_scene, tmp_path / "replay.html", viz.ReplayConfig(play=False))
    commands = [umsgpack.unpackb(base64.b64decode(data)) for data in
                re.findall(r'fetch\("data:application/octet-binary;base64,([^"]+)"\)', page.read_text())]
    drawn = {c["type"]: c for c in commands if c.get("path") == "/meshcat/sydebo/obstacles/pillar"}
    (geometry,) = drawn["set_object"]["object"]["geometries"]
    assert geometry["type"] == "BoxGeometry"
    assert [geometry["width"], geometry["height"], geometry["depth"]] == pytest.approx(pillar.size)
    pose = np.array(drawn["set_transform"]["matrix"]).reshape(4, 4).T  # meshcat's matrices are column-major
    c, s = math.cos(pillar.yaw), math.sin(pillar.yaw)
    np.testing.assert_allclose(pose[:3, :3], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(pose[:, 3], [*pillar.centre, 1.0], atol=1e-12)


def test_bad_input():
    with pytest.raises(viz.VizError, match="needs the run's scene"):
        viz.write_replay_html(RunData([]), None, "/tmp/never.html")


def listening_addresses(pid: int) -> set[tuple[str, int]]:
    """(address, port) of the TCP sockets a process listens on, from /proc (Linux)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # LISTEN
                address, port = fields[1].split(":")
                found.add((address, int(port, 16)))
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_live_viewer_binds_localhost_and_shuts_down():
    with viz.LiveViewer() as viewer:
        pid = viewer.process.pid
        addresses = listening_addresses(pid)
        assert addresses, "the server listens on nothing"
        loopback = {"0100007F", "00000000000000000000000001000000"}
        assert all(address in loopback for address, _ in addresses), addresses
        assert viewer.url.startswith("http://127.0.0.1:")
        page = urllib.request.urlopen(viewer.url, timeout=10).read()
        assert b"meshcat" in page.lower()
        viewer.show(load_scene("clutter"), q=Q0)  # the server takes the scene's commands
    assert viewer.process.poll() is not None  # closed with the block


CHILD = textwrap.dedent("""
    import sys, time
    from sydebo.viz import LiveViewer
    viewer = LiveViewer()
    print(viewer.process.pid, flush=True)
    time.sleep(600)
""")


@pytest.mark.skipif(not Path("/proc").exists(), reason="needs Linux /proc")
def test_live_server_dies_with_a_killed_parent():
    parent = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, cwd=REPO)
    server = None
    try:
        server = int(parent.stdout.readline())
        assert Path(f"/proc/{server}").exists()
    finally:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=30)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        if not Path(f"/proc/{server}").exists() or "Z" in Path(f"/proc/{server}/stat").read_text().split()[2]:
            break
        time.sleep(0.1)
    else:
        os.kill(server, signal.SIGKILL)
        pytest.fail("the meshcat server outlived its killed parent")
