"""Viewer: meshcat scenes of the robot, tables, belt, bins, obstacles and boxes, and plan replays.

* `write_replay_html(run, scene, path)` writes a standalone ``replay.html`` (meshcat's static page:
  the viewer's JavaScript and every drawing command inline, no server, no network) with the plan as
  an animation: the arm follows the joint trajectory, a held box moves rigidly with the hand, a box
  released at speed flies ballistically until it lands, boxes recorded in a segment's
  ``object_poses`` follow those poses, untouched belt boxes and the belt's stripes move at the belt
  velocity (the frames of `sydebo.playback`).
* `write_execution_html(report, scene, path)` writes the same page for an execution in MuJoCo
  (`sydebo.sim.execute`): the arm and the boxes as simulated, the plan as a translucent ghost.
* `LiveViewer` is the live viewer for notebooks. It starts meshcat's server itself, changed in two
  ways: its web server binds to 127.0.0.1 only (meshcat's own listens on every interface), and it
  exits when the process that started it dies (meshcat starts it in a new session, where it outlives
  a killed parent). Use it as a context manager, or call ``close()``; it is also closed at exit.

The scene is built without a server (`build_scene` records meshcat's commands in memory), so writing
a replay needs no port and leaves no process behind. Robot geometry comes from the URDF's primitive
visuals (cylinders, spheres, boxes with their materials), posed by `sydebo.kinematics.frame_pose` and
the scene's robot base pose.
"""

from __future__ import annotations

import atexit
import base64
import contextlib
import io
import dataclasses
import math
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from . import playback
from .config import setting, validate
from .errors import SydeboError
from .robot import RobotModel, load_robot, urdf_shapes
from .spatial import yaw_pose
from .trajectory import as_rundata

TABLE_COLOUR = 0x9b7653
BELT_COLOUR = 0x303030
BIN_COLOUR = 0x8a8f99
OBSTACLE_COLOUR = 0xa6a6a6
OBSTACLE_OPACITY = 0.7  # the arm behind a pillar stays in sight
BOX_COLOURS = {"red": 0xd62020, "black": 0x1a1a1a}
DEFAULT_LINK_COLOUR = 0x888888  # a URDF visual without a material
GHOST_OPACITY = 0.3  # the plan drawn beside what the simulator did


class VizError(SydeboError):
    """Bad input to the viewer (no scene, an unknown box, a run without segments...)."""


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """``fps``: animation frames per second of plan time; ``throw_speed``: a box released faster
    than this (m/s) flies; ``belt_stripe_spacing`` (m) of the belt's moving marks."""

    fps: float = setting("positive", default=playback.DEFAULT_FPS)
    throw_speed: float = setting("non_negative", default=playback.THROW_SPEED)
    belt_stripe_spacing: float = setting("positive", default=0.25)
    play: bool = True

    def __post_init__(self):
        validate(self)


# ------------------------------------------------------------------------------------------------
# meshcat without a server
# ------------------------------------------------------------------------------------------------
class OfflineWindow:
    """Stands in for meshcat's `ViewerWindow`: keeps the scene tree's commands in memory, as meshcat's
    server does, so `static_html` needs no server."""

    def __init__(self):
        self.nodes: dict[str, dict[str, Any]] = {}
        self.animations: list[bytes] = []

    def send(self, command) -> None:
        import umsgpack

        data = command.lower()
        packed = umsgpack.packb(data)
        kind, path = data["type"], data.get("path", "")
        if kind == "set_animation":
            self.animations.append(packed)
            return
        if kind == "delete":
            for key in [k for k in self.nodes if k == path or k.startswith(path.rstrip("/") + "/")]:
                del self.nodes[key]
            return
        node = self.nodes.setdefault(path, {"object": None, "transform": None, "properties": []})
        if kind == "set_object":
            node["object"], node["properties"] = packed, []
        elif kind == "set_transform":
            node["transform"] = packed
        elif kind == "set_property":
            node["properties"].append(packed)

    def commands(self) -> list[bytes]:
        out = []
        for node in self.nodes.values():
            if node["object"] is not None:
                out.append(node["object"])
            out.extend(node["properties"])
            if node["transform"] is not None:
                out.append(node["transform"])
        return out + self.animations

    def static_html(self) -> str:
        """The page meshcat's server would give for this scene (its ``get_scene`` answer)."""
        from meshcat.servers.zmqserver import VIEWER_ROOT

        script = Path(VIEWER_ROOT, "main.min.js").read_text()
        commands = "".join(
            'fetch("data:application/octet-binary;base64,{}")\n'
            "    .then(res => res.arrayBuffer())\n"
            "    .then(buffer => viewer.handle_command_bytearray(new Uint8Array(buffer)));\n".format(
                base64.b64encode(c).decode()) for c in self.commands())
        return ("<!DOCTYPE html>\n<html>\n<head><meta charset=utf-8><title>sydebo replay</title></head>\n<body>\n"
                '<div id="meshcat-pane"></div>\n<script>\n' + script + "\n</script>\n<script>\n"
                'var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));\n' + commands +
                "</script>\n<style> body {margin: 0;} #meshcat-pane {width: 100vw; height: 100vh; overflow: hidden;} "
                "</style>\n</body>\n</html>\n")


def offline_visualizer():
    """A meshcat `Visualizer` that records into an `OfflineWindow` (``vis.window``)."""
    import meshcat

    return meshcat.Visualizer(window=OfflineWindow())


# ------------------------------------------------------------------------------------------------
# Geometry
# ------------------------------------------------------------------------------------------------
def _geometry(kind: str, size):
    import meshcat.geometry as g

    if kind == "box":
        return g.Box(list(size))
    if kind == "sphere":
        return g.Sphere(size[0])
    return g.Cylinder(size[1], size[0])


# meshcat cylinders run along y; URDF cylinders along z
_CYLINDER_FIX = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])


def build_scene(vis, scene, robot: RobotModel | None = None, q=None, config: ReplayConfig = ReplayConfig()) -> None:
    """Draw the scene (and the robot at ``q``, default zeros) into a meshcat visualizer ``vis``."""
    import meshcat.geometry as g

    robot = robot or load_robot(scene.robot.model)
    vis["sydebo"].delete()
    root = vis["sydebo"]
    _draw_robot(root["robot"], robot)
    for table in scene.tables:
        node = root["tables"][table.name]
        node.set_object(g.Box([table.size[0], table.size[1], table.thickness]), g.MeshLambertMaterial(color=TABLE_COLOUR))
        node.set_transform(yaw_pose((*table.centre, table.top_z - table.thickness / 2), table.yaw))
    if scene.belt is not None:
        belt = scene.belt
        node = root["belt"]["surface"]
        node.set_object(g.Box([belt.size[0], belt.size[1], belt.thickness]), g.MeshLambertMaterial(color=BELT_COLOUR))
        node.set_transform(yaw_pose((*belt.centre, belt.top_z - belt.thickness / 2), belt.yaw))
        spacing = config.belt_stripe_spacing
        for i, offset in enumerate(np.arange(-6.0, 6.0, spacing)):
            stripe = root["belt"]["stripes"][f"stripe_{i}"]
            stripe.set_object(g.Box([belt.size[0] * 0.98, 0.02, 0.002]), g.MeshLambertMaterial(color=0x707070))
            local = np.array([0.0, offset])
            c, s = math.cos(belt.yaw), math.sin(belt.yaw)
            xy = np.array(belt.centre) + [c * local[0] - s * local[1], s * local[0] + c * local[1]]
            stripe.set_transform(yaw_pose((*xy, belt.top_z + 0.001), belt.yaw))
    for bin_ in scene.bins:
        base = yaw_pose((*bin_.centre, bin_.bottom_z), bin_.yaw)
        for part, solid in bin_.parts().items():
            node = root["bins"][bin_.name][part]
            node.set_object(g.Box(list(solid.size)), g.MeshLambertMaterial(color=BIN_COLOUR))
            node.set_transform(base @ yaw_pose(solid.centre))
    for obstacle in scene.obstacles:
        solid = obstacle.solid()
        node = root["obstacles"][obstacle.name]
        node.set_object(g.Box(list(solid.size)), _material(OBSTACLE_COLOUR, OBSTACLE_OPACITY))
        node.set_transform(yaw_pose(solid.centre, solid.yaw))
    _draw_boxes(root["boxes"], scene)
    q = np.zeros(robot.nq) if q is None else np.asarray(q, dtype=float)
    for link, transform in playback.link_poses(robot, scene, q[None]).items():
        root["robot"][link].set_transform(transform[0])
    # look at the robot's workspace from the front left, above
    base = np.array(scene.robot.position)
    vis["/Cameras/default"].set_transform(yaw_pose(base + [0.4, 0.0, 0.0]))
    vis["/Cameras/default/rotated/<object>"].set_property("position", [2.2, 1.2, 1.6])


def _draw_robot(node, robot: RobotModel, opacity: float = 1.0) -> None:
    """The robot's URDF visuals under ``node``, one child per link (posed by the caller)."""
    import meshcat.geometry as g

    for visual_index, visual in enumerate(urdf_shapes(robot.urdf_path, "visual")):
        origin = visual.origin @ _CYLINDER_FIX if visual.kind == "cylinder" else visual.origin
        child = node[visual.link][f"visual_{visual_index}"]
        colour = DEFAULT_LINK_COLOUR if visual.colour is None else visual.colour
        child.set_object(_geometry(visual.kind, visual.size), _material(colour, opacity))
        child.set_transform(origin)


def _draw_boxes(node, scene, opacity: float = 1.0) -> None:
    """The scene's boxes under ``node`` at their scene poses."""
    import meshcat.geometry as g

    for box in scene.boxes:
        child = node[box.name]
        child.set_object(g.Box(list(box.size)), _material(BOX_COLOURS.get(box.colour, 0x3060c0), opacity))
        child.set_transform(yaw_pose(box.position, box.yaw))


def _material(colour: int, opacity: float):
    import meshcat.geometry as g

    if opacity >= 1.0:
        return g.MeshLambertMaterial(color=colour)
    return g.MeshLambertMaterial(color=colour, opacity=opacity, transparent=True, depthWrite=False)


# ------------------------------------------------------------------------------------------------
# Replay
# ------------------------------------------------------------------------------------------------
def add_replay(vis, run, scene, robot: RobotModel | None = None, config: ReplayConfig = ReplayConfig()) -> int:
    """Add the run's animation to a visualizer whose scene `build_scene` drew; returns the frame count."""
    times, links, boxes = playback.frames(run, scene, robot, config.fps, config.throw_speed)
    _animate(vis, times, {("robot", link): poses for link, poses in links.items()}
             | {("boxes", name): poses for name, poses in boxes.items()}, scene, config)
    return times.size


def _animate(vis, times: np.ndarray, tracks: dict[tuple[str, ...], np.ndarray], scene, config: ReplayConfig) -> None:
    """An animation of frames at ``times``: each track (a node path under the scene's root -> its
    poses ``[F, 4, 4]``) posed per frame, the belt's stripes moving at the belt velocity."""
    from meshcat.animation import Animation

    animation = Animation(default_framerate=config.fps)
    root = vis["sydebo"]
    belt = scene.belt
    for f, t in enumerate(times):
        with animation.at_frame(root, f) as frame:
            for path, poses in tracks.items():
                node = frame
                for name in path:
                    node = node[name]
                node.set_transform(poses[f])
            if belt is not None:
                shift = (np.array(belt.velocity) * (t - times[0]))
                along = np.linalg.norm(shift)
                if along > 0:
                    shift = shift / along * (along % config.belt_stripe_spacing)
                frame["belt"]["stripes"].set_transform(yaw_pose(shift))
    vis.set_animation(animation, play=config.play, repetitions=1)


def write_replay_html(run_or_plan, scene, path: str | Path, config: ReplayConfig = ReplayConfig(),
                      robot: RobotModel | None = None) -> Path:
    """Write the standalone replay page of a run (a `RunData` or ``Plan``) in ``scene`` (a `Scene`
    or a scene name/path) to ``path``. Needs no server; returns the path."""
    from .scenes import Scene, load_scene

    if scene is None:
        raise VizError("write_replay_html needs the run's scene")
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    run = as_rundata(run_or_plan)
    vis = offline_visualizer()
    q0 = run.segments[0].q[0] if run.segments else None
    build_scene(vis, scene, robot, q0, config)
    add_replay(vis, run, scene, robot, config)
    path = Path(path)
    path.write_text(vis.window.static_html())
    return path


def write_execution_html(report, scene, path: str | Path, config: ReplayConfig = ReplayConfig(),
                         robot: RobotModel | None = None) -> Path:
    """Write the standalone replay page of an execution (`sydebo.sim.ExecutionReport`): the arm and the
    boxes as MuJoCo moved them (its 50 Hz frames), and the plan as it was commanded as a translucent
    ghost (arm and boxes, the frames of `sydebo.playback`). Returns the path."""
    from .scenes import Scene, load_scene

    if scene is None:
        raise VizError("write_execution_html needs the execution's scene")
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    robot = robot or load_robot(scene.robot.model)
    times, ghost_links, ghost_boxes = playback.frames(report.run, scene, robot, config.fps, config.throw_speed)
    frame = np.clip(np.searchsorted(report.frame_t, times - 1e-9), 0, report.frame_t.size - 1)
    links = playback.link_poses(robot, scene, report.frame_q[frame])
    boxes = {name: _pose_matrices(poses[frame]) for name, poses in report.frame_boxes.items()}
    vis = offline_visualizer()
    build_scene(vis, scene, robot, report.frame_q[0], config)
    root = vis["sydebo"]
    _draw_robot(root["ghost"]["robot"], robot, GHOST_OPACITY)
    _draw_boxes(root["ghost"]["boxes"], scene, GHOST_OPACITY)
    tracks = {("robot", link): poses for link, poses in links.items()}
    tracks |= {("boxes", name): poses for name, poses in boxes.items()}
    tracks |= {("ghost", "robot", link): poses for link, poses in ghost_links.items()}
    tracks |= {("ghost", "boxes", name): poses for name, poses in ghost_boxes.items()}
    _animate(vis, times, tracks, scene, config)
    path = Path(path)
    path.write_text(vis.window.static_html())
    return path


def _pose_matrices(poses: np.ndarray) -> np.ndarray:
    """``[F, 7]`` positions and quaternions (w, x, y, z) -> ``[F, 4, 4]`` poses."""
    import torch

    from .spatial import quaternion_to_matrix

    out = np.tile(np.eye(4), (poses.shape[0], 1, 1))
    out[:, :3, :3] = quaternion_to_matrix(torch.from_numpy(np.ascontiguousarray(poses[:, 3:]))).numpy()
    out[:, :3, 3] = poses[:, :3]
    return out


def write_scene_html(scene, path: str | Path, q=None, robot: RobotModel | None = None) -> Path:
    """A standalone page of the scene alone (robot at ``q``)."""
    from .scenes import Scene, load_scene

    scene = scene if isinstance(scene, Scene) else load_scene(scene)
    vis = offline_visualizer()
    build_scene(vis, scene, robot, q)
    path = Path(path)
    path.write_text(vis.window.static_html())
    return path


# ------------------------------------------------------------------------------------------------
# Live viewer
# ------------------------------------------------------------------------------------------------
_SERVER = r"""
import ctypes, os, signal, sys, threading, time
parent = int(sys.argv[1])
try:  # Linux: die with the parent at once
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
except Exception:
    pass
def watchdog():  # everywhere: notice the parent is gone within half a second
    while True:
        if os.getppid() != parent:
            os._exit(0)
        time.sleep(0.5)
threading.Thread(target=watchdog, daemon=True).start()
import tornado.web
_listen = tornado.web.Application.listen
def listen(self, port, address="127.0.0.1", **kwargs):
    return _listen(self, port, address="127.0.0.1", **kwargs)
tornado.web.Application.listen = listen
from meshcat.servers.zmqserver import ZMQWebSocketBridge
bridge = ZMQWebSocketBridge(host="127.0.0.1")
print("zmq_url=" + bridge.zmq_url, flush=True)
print("web_url=" + bridge.web_url, flush=True)
sys.stderr = open(os.devnull, "w")
bridge.run()
"""


class LiveViewer:
    """A meshcat server on 127.0.0.1 that dies with this process; ``.vis`` is its `Visualizer`,
    ``.url`` the page to open. Close it with ``close()`` or a ``with`` block."""

    def __init__(self, timeout: float = 30.0):
        import meshcat

        self.process = subprocess.Popen([sys.executable, "-u", "-c", _SERVER, str(os.getpid())],
                                        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        urls = {}
        # A blocking read, with a timer that kills a server that never answers.
        timer = threading.Timer(timeout, self.process.kill)
        timer.start()
        try:
            while len(urls) < 2:
                line = self.process.stdout.readline().decode().strip()
                if not line:
                    break  # the server exited (or was killed by the timer)
                if "=" in line:
                    key, value = line.split("=", 1)
                    urls[key] = value
        finally:
            timer.cancel()
        if len(urls) < 2:
            self.close()
            raise RuntimeError("the meshcat server did not start")
        self.zmq_url, self.url = urls["zmq_url"], urls["web_url"]
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL; a library must not
            self.vis = meshcat.Visualizer(zmq_url=self.zmq_url)
        atexit.register(self.close)

    def show(self, scene, q=None, robot: RobotModel | None = None) -> None:
        build_scene(self.vis, scene, robot, q)

    def replay(self, run, scene, robot: RobotModel | None = None, config: ReplayConfig = ReplayConfig()) -> None:
        run = as_rundata(run)
        build_scene(self.vis, scene, robot, run.segments[0].q[0] if run.segments else None, config)
        add_replay(self.vis, run, scene, robot, config)

    def close(self) -> None:
        process = getattr(self, "process", None)
        if process is not None and process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        vis = getattr(self, "vis", None)
        if vis is not None:
            try:
                vis.window.zmq_socket.close(linger=0)
            except Exception:  # noqa: BLE001 - the socket may already be gone
                pass
            self.vis = None

    def __enter__(self) -> "LiveViewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
