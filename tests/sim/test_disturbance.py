"""Disturbances: read and checked with clear errors, sampled reproducibly within their ranges, and each
physical one changes the simulated world as it says; what an executor observes."""

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from sydebo import sim  # noqa: E402
from sydebo.errors import ConfigError  # noqa: E402
from sydebo.scenes import load_scene  # noqa: E402

from .helpers import BELT_VELOCITY, Q_HOME, belt_scene  # noqa: E402


def run_for(seconds, scene, disturbance=None):
    """The plant with the arm held at Q_HOME, after ``seconds``; returns the box_0 position then."""
    simulation = sim.Simulation(scene, disturbance=disturbance, q0=Q_HOME)
    for _ in range(int(round(seconds / simulation.config.timestep))):
        simulation.step()
    return simulation.state().box_poses["box_0"][:3]


def test_read_from_yaml_and_back(tmp_path):
    path = tmp_path / "disturbance.yaml"
    path.write_text("belt_speed_scale: 1.2\nbelt_delay: 0.25\nbox_offsets:\n  box_0: [0.01, -0.02, 0.05]\n"
                    "box_mass_scale: 1.5\njoint_damping: urdf\nobservation_noise: 0.003\nobservation_delay: 0.1\n")
    disturbance = sim.Disturbance.load(path)
    assert disturbance == sim.Disturbance(belt_speed_scale=1.2, belt_delay=0.25, box_offsets={"box_0": (0.01, -0.02, 0.05)},
                                          box_mass_scale=1.5, joint_damping="urdf", observation_noise=0.003,
                                          observation_delay=0.1)
    assert sim.Disturbance.from_dict(disturbance.to_dict()) == disturbance
    (tmp_path / "empty.yaml").write_text("")
    assert sim.Disturbance.load(tmp_path / "empty.yaml") == sim.Disturbance()
    assert isinstance(sim.Disturbance.from_dict({"belt_delay": 1}).belt_delay, float)


@pytest.mark.parametrize("mapping, message", [
    ({"belt_speed": 1.1}, "belt_speed: unknown key ['belt_speed']; known: ['belt_delay', 'belt_speed_scale', "),
    ({"belt_speed_scale": -0.5}, "belt_speed_scale: expected >= 0, got -0.5"),
    ({"belt_delay": -1}, "belt_delay: expected >= 0, got -1"),
    ({"observation_noise": math.nan}, "observation_noise: expected a finite number, got nan"),
    ({"observation_delay": math.inf}, "observation_delay: expected a finite number, got inf"),
    ({"box_mass_scale": 0.0}, "box_mass_scale: expected > 0, got 0.0"),
    ({"belt_delay": "soon"}, "belt_delay: expected a finite number, got 'soon'"),
    ({"belt_delay": True}, "belt_delay: expected a finite number, got True"),
    ({"joint_damping": "some"}, "joint_damping: expected one of ['zero', 'urdf'], got 'some'"),
    ({"box_offsets": [0.01, 0.0, 0.0]}, "box_offsets: expected a mapping, got [0.01, 0.0, 0.0]"),
    ({"box_offsets": {"box_0": [0.01, 0.0]}}, "box_offsets.box_0: expected a list of 3 values, got [0.01, 0.0]"),
    ({"box_offsets": {"box_0": [0.01, math.nan, 0.0]}}, "box_offsets.box_0[1]: expected a finite number, got nan"),
])
def test_bad_values_name_their_key(mapping, message):
    with pytest.raises(ConfigError) as error:
        sim.Disturbance.from_dict(mapping, source="run.yaml")
    assert str(error.value).startswith("run.yaml: ") and message in str(error.value)


def test_bad_files_and_boxes_the_scene_lacks(tmp_path):
    with pytest.raises(ConfigError, match=r"expected a mapping of Disturbance settings, got \[1, 2\]"):
        sim.Disturbance.from_dict([1, 2])
    (tmp_path / "bad.yaml").write_text("belt_delay: [")
    with pytest.raises(ConfigError, match="bad.yaml, line 1: not valid YAML"):
        sim.Disturbance.load(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="missing.yaml: file not found"):
        sim.Disturbance.load(tmp_path / "missing.yaml")
    (tmp_path / "typo.yaml").write_text("belt_delay: 0.1\nbelt_speed_scal: 1.2\n")
    with pytest.raises(ConfigError, match="typo.yaml, line 2: belt_speed_scal: unknown key"):
        sim.Disturbance.load(tmp_path / "typo.yaml")
    ghost = sim.Disturbance(box_offsets={"box_99": (0.01, 0.0, 0.0), "box_0": (0.0, 0.0, 0.0)})
    with pytest.raises(ConfigError, match=r"box_offsets: names box_99, which scene 'one_box_on_a_belt' lacks "
                                          r"\(its boxes: box_0\)"):
        sim.build_model(belt_scene(), disturbance=ghost)


def test_sample_is_reproducible_and_within_its_ranges():
    conveyor, clutter = load_scene("conveyor"), load_scene("clutter")
    first = sim.Disturbance.sample(1.0, np.random.default_rng(7), conveyor)
    assert first == sim.Disturbance.sample(1.0, np.random.default_rng(7), conveyor)
    assert first != sim.Disturbance.sample(1.0, np.random.default_rng(8), conveyor)
    for magnitude in (1.0, 0.5):
        draws = [sim.Disturbance.sample(magnitude, np.random.default_rng(seed), conveyor) for seed in range(200)]
        scales = np.array([d.belt_speed_scale for d in draws])
        delays = np.array([d.belt_delay for d in draws])
        offsets = np.array([offset for d in draws for offset in d.box_offsets.values()])
        shifts, yaws = np.linalg.norm(offsets[:, :2], axis=1), np.abs(offsets[:, 2])
        assert np.all(np.abs(scales - 1) <= 0.2 * magnitude) and np.abs(scales - 1).max() > 0.18 * magnitude
        assert np.all((0 <= delays) & (delays <= 0.5 * magnitude)) and delays.max() > 0.45 * magnitude
        assert shifts.max() <= 0.02 * magnitude and shifts.max() > 0.019 * magnitude
        assert yaws.max() <= math.radians(5) * magnitude and yaws.max() > math.radians(4.9) * magnitude
        angles = np.arctan2(offsets[:, 1], offsets[:, 0])
        assert np.histogram(angles, bins=4, range=(-np.pi, np.pi))[0].min() > len(angles) / 4 * 0.8  # any direction
        assert all(d.box_mass_scale == 1.0 and d.joint_damping == "zero" and d.observation_noise == 0 for d in draws)
    assert set(first.box_offsets) == {box.name for box in conveyor.boxes}
    beltless = sim.Disturbance.sample(1.0, np.random.default_rng(7), clutter)
    assert beltless.belt_speed_scale == 1.0 and beltless.belt_delay == 0.0  # nothing to disturb
    still = sim.Disturbance.sample(0.0, np.random.default_rng(7), conveyor)
    assert still.belt_speed_scale == 1.0 and all(not any(o) for o in still.box_offsets.values())
    with pytest.raises(ConfigError, match="magnitude: expected a disturbance magnitude >= 0, got -1.0"):
        sim.Disturbance.sample(-1.0, np.random.default_rng(7), conveyor)


def test_belt_speed_and_delay_move_the_box_as_they_say():
    scene = belt_scene()
    start = np.array(scene.box("box_0").position)
    nominal = run_for(2.0, scene) - start
    faster = run_for(2.0, scene, sim.Disturbance(belt_speed_scale=1.2)) - start
    np.testing.assert_allclose(nominal, np.array(BELT_VELOCITY) * 2.0, atol=2e-4)
    assert faster[1] - nominal[1] == pytest.approx(0.2 * 0.033 * 2.0, abs=2e-4)  # 13 mm further
    late = sim.Disturbance(belt_delay=0.5)
    assert np.linalg.norm(run_for(0.49, scene, late)[:2] - start[:2]) <= 1e-6  # still while the belt waits
    # then carried; MuJoCo's soft friction takes up the belt's sudden start over its ~20 ms time
    # constant, so the box lags by 0.3 mm (measured)
    assert run_for(2.0, scene, late)[1] - start[1] == pytest.approx(0.033 * 1.5, abs=5e-4)
    stopped = sim.build_model(scene, disturbance=sim.Disturbance(belt_speed_scale=0.0))
    assert stopped.belt_travel(5.0) == (0.0, 0.0) and np.allclose(stopped.free_box_position("box_0", 5.0), start)


def test_offsets_masses_and_damping_change_the_plant():
    scene = belt_scene()
    shifted = sim.Simulation(scene, disturbance=sim.Disturbance(belt_delay=10.0, box_offsets={"box_0": (0.01, -0.015, 0.1)}))
    pose = shifted.state().box_poses["box_0"]
    np.testing.assert_allclose(pose[:3], np.array(scene.box("box_0").position) + [0.01, -0.015, 0.0], atol=1e-12)
    np.testing.assert_allclose(pose[3:], [math.cos(0.05), 0.0, 0.0, math.sin(0.05)], atol=1e-12)
    heavy = sim.build_model(scene, disturbance=sim.Disturbance(box_mass_scale=2.5))
    nominal = sim.build_model(scene)
    body = nominal.boxes["box_0"]["body"]
    assert nominal.model.body_mass[body] == pytest.approx(0.1)  # the catalogue's red block
    assert heavy.model.body_mass[body] == pytest.approx(0.25)
    np.testing.assert_allclose(heavy.model.body_inertia[body], 2.5 * nominal.model.body_inertia[body])
    damped = sim.build_model(scene, disturbance=sim.Disturbance(joint_damping="urdf"))
    np.testing.assert_allclose(damped.model.dof_damping[damped.dofs], 0.5)
    assert np.all(nominal.model.dof_damping[nominal.dofs] == 0.0)


def test_unknown_damping_is_a_tracking_disturbance(smooth_run):
    """URDF damping in the plant that the controller (joint_damping "zero") does not compensate: the
    PD rejects it only in part."""
    nominal = sim.track(smooth_run)
    damped = sim.track(smooth_run, disturbance=sim.Disturbance(joint_damping="urdf"))
    assert damped.fingertip_error_mean > 5 * nominal.fingertip_error_mean
    assert damped.outcome is None  # no scene, nothing to judge


def test_offsets_are_clipped_so_boxes_never_start_interpenetrating():
    import mujoco

    scene = load_scene("clutter")
    box_6, box_7 = scene.box("box_6"), scene.box("box_7")  # 10 cm apart along x, 2.5 cm along y
    toward = np.array(box_7.position[:2]) - box_6.position[:2]
    push = 0.05 * toward / np.linalg.norm(toward)
    disturbance = sim.Disturbance(box_offsets={"box_6": (*push, 0.0), "box_7": (*-push, 0.3), "box_0": (0.01, 0.0, 0.0)})
    plant = sim.build_model(scene, disturbance=disturbance)
    assert plant.box_offsets["box_0"] == (0.01, 0.0, 0.0)  # clear: applied whole
    applied_6, applied_7 = np.array(plant.box_offsets["box_6"]), np.array(plant.box_offsets["box_7"])
    assert 0.0 < np.linalg.norm(applied_6[:2]) < 0.05  # scaled back along itself ...
    np.testing.assert_allclose(applied_6[:2] / np.linalg.norm(applied_6[:2]), push / np.linalg.norm(push))
    assert np.linalg.norm(applied_7) < np.linalg.norm([*push, 0.3])
    solids = [box.solid() for box in plant.start_boxes.values()]
    assert not any(a.overlaps(b) for i, a in enumerate(solids) for b in solids[i + 1:])  # ... until clear,
    further = dataclasses.replace(plant.start_boxes["box_6"], position=tuple(
        np.array(plant.start_boxes["box_6"].position) + [*(1e-3 * push / np.linalg.norm(push)), 0.0]))
    assert further.solid().overlaps(plant.start_boxes["box_7"].solid())  # ... and no further
    data = mujoco.MjData(plant.model)
    mujoco.mj_forward(plant.model, data)
    assert data.ncon > 0 and data.contact.dist[: data.ncon].min() >= -1e-6  # nothing starts inside anything


def test_observer_delays_and_blurs_the_box_positions():
    rng = np.random.default_rng(3)
    observer = sim.BoxObserver(sim.Disturbance(observation_delay=0.1, observation_noise=0.004), rng)
    times = np.arange(0.0, 3.0, 1e-3)
    seen = []
    for t in times:
        true = {"box_0": np.array([0.5, 0.033 * t, 0.8, 1.0, 0.0, 0.0, 0.0])}
        seen.append(observer.observe(t, true)["box_0"])
    seen = np.array(seen)
    late = times >= 0.1
    errors = seen[late, :3] - np.stack([np.full(late.sum(), 0.5), 0.033 * (times[late] - 0.1), np.full(late.sum(), 0.8)], 1)
    assert np.abs(errors.mean(axis=0)).max() < 3e-4  # no bias: 0.1 s old ...
    np.testing.assert_allclose(errors.std(axis=0), 0.004, rtol=0.05)  # ... with 4 mm of noise
    np.testing.assert_array_equal(seen[:, 3:], np.tile([1.0, 0.0, 0.0, 0.0], (len(times), 1)))  # orientation as is
    assert np.abs(seen[~late, 1]).max() < 0.02  # before 0.1 s: the first pose recorded, with noise
    exact = sim.BoxObserver(sim.Disturbance(), rng)
    pose = np.array([0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(exact.observe(0.0, {"box_0": pose})["box_0"], pose)
    with pytest.raises(sim.SimError, match="in time order"):
        exact.observe(-1.0, {"box_0": pose})
    assert dataclasses.is_dataclass(sim.Disturbance) and sim.Disturbance.__dataclass_params__.frozen


def test_track_command_reads_a_disturbance_file(tmp_path, smooth_run, capsys):
    from sydebo import cli, records

    folder = records.write_run(smooth_run, tmp_path / "run", record_config=records.RecordConfig(replay_html=False))
    (tmp_path / "bad.yaml").write_text("belt_delay: -1\n")
    assert cli.main(["track", str(folder), "--no-pd", "--mcap-only", "--disturbance", str(tmp_path / "bad.yaml")]) == 2
    assert "bad.yaml, line 1: belt_delay: expected >= 0, got -1" in capsys.readouterr().err
    (tmp_path / "damped.yaml").write_text("joint_damping: urdf\n")
    status = cli.main(["track", str(folder), "--no-pd", "--mcap-only", "--disturbance", str(tmp_path / "damped.yaml")])
    out = capsys.readouterr().out
    assert status == 1 and "not followed (PD + feed-forward): segment 0" in out, out
    damped = records.load_run(folder, strict=False)["tracking_summary"]["fingertip_error_mean"].iloc[0]
    assert damped > 5 * sim.track(smooth_run).fingertip_error_mean  # the plant's unknown damping
