"""The paper's environments (envs/): geometry, episodes, ground truth, data collection."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import collect as collect_mod
from envs import dataset
from envs.four_colored_rooms import ROOMS
from envs.headless import OpenGLUnavailableError, import_miniworld, missing_libraries
from envs.starmaze import ARM_BOX_POS, HUB_OUTLINE
from envs.textures import paper_texture, png_pixels

LIMITS = {e.id: e.max_episode_steps for e in envs.ENVS}
EMPTY_IDS = [e.id for e in envs.ENVS if not e.has_target]


@pytest.fixture
def make():
    """gym.make that closes what it made."""
    made = []

    def _make(env_id, **kwargs):
        env = gym.make(env_id, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----- every environment ---------------------------------------------------------------------


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_resets_and_steps_headless(make, env_id):
    env = make(env_id)
    assert env.observation_space.shape == (60, 80, 3)
    assert env.action_space == gym.spaces.Discrete(3)
    assert env.unwrapped.max_episode_steps == LIMITS[env_id]
    assert (env.unwrapped.box is None) == (env_id in EMPTY_IDS)

    obs, info = env.reset(seed=0)
    polygons = envs.floor_polygons(env)
    frames = []
    for action in [2, 2, 0, 2, 1, 2]:
        assert obs.shape == (60, 80, 3) and obs.dtype == np.uint8
        frames.append(obs)
        assert info["pos"].shape == (2,)
        assert envs.inside_layout(polygons, info["pos"][None])[0]
        assert 0 <= info["heading"] < 2 * math.pi
        np.testing.assert_allclose(info["pos"], env.unwrapped.agent.pos[[0, 2]])
        obs, reward, terminated, truncated, info = env.step(action)

    assert np.std(frames) > 5  # actual rendered views, not blank frames
    with pytest.raises(ValueError, match="invalid action"):
        env.step(3)


def test_a_refused_reset_leaves_the_environment_usable_and_the_api_is_gymnasiums(make):
    from gymnasium.utils.env_checker import check_env

    env = make("MiniWorld-StarMazeArm-v0")
    for seed in (-1, 1.5, "0"):
        with pytest.raises(ValueError, match="seed must be a whole number >= 0"):
            env.reset(seed=seed)
    obs, _ = env.reset(seed=1)
    assert env.step(2)[0].shape == obs.shape  # no PassiveEnvChecker left in a broken state
    check_env(env.unwrapped, skip_render_check=True)  # what that checker would have checked


@pytest.mark.parametrize("env_id", ["MiniWorld-StarMazeRandom-v0", "MiniWorld-FourColoredRooms-v0"])
def test_seeded_resets_are_reproducible(make, env_id):
    env = make(env_id)
    actions = [2, 0, 2, 2, 1, 2, 2]

    def rollout(seed):
        obs, info = env.reset(seed=seed)
        frames, poses = [obs], [info["pos"]]
        for a in actions:
            obs, _, _, _, info = env.step(a)
            frames.append(obs)
            poses.append(info["pos"])
        return np.stack(frames), np.stack(poses), env.unwrapped.box.pos.copy()

    first, again, other = rollout(3), rollout(3), rollout(4)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[1], other[1])
    assert not np.array_equal(first[2], other[2])


@pytest.mark.parametrize("env_id", EMPTY_IDS)
def test_empty_variants_have_no_box_and_run_to_the_limit(make, env_id):
    env = make(env_id)
    env.reset(seed=1)
    assert env.unwrapped.box is None
    assert not any(type(e).__name__ == "Box" for e in env.unwrapped.entities)
    rng = np.random.default_rng(0)
    limit = LIMITS[env_id]
    for t in range(1, limit + 1):
        _, reward, terminated, truncated, _ = env.step(int(rng.integers(3)))
        assert not terminated and reward == 0
        assert truncated == (t == limit)


def test_an_episode_end_says_whether_the_agent_is_in_the_room_it_began_in(make):
    env = make("MiniWorld-WallGapEmpty-v0")  # begins in the upper half (z > 0)
    for moved in (False, True):
        env.reset(seed=3)
        for _ in range(299):
            _, _, _, _, info = env.step(0)  # turning on the spot
            assert "ended_in_start_room" not in info  # the episode goes on
        if moved:  # through the gap into the lower half
            env.unwrapped.agent.pos = np.array([0.0, 0.0, -4.0])
        _, _, _, truncated, info = env.step(0)
        assert truncated and info["ended_in_start_room"] is (not moved)
        assert "box_in_start_room" not in info and "box_seen" not in info  # no box


def test_an_episode_end_says_whether_the_box_is_in_the_room_the_agent_began_in(make):
    env = make("MiniWorld-FourColoredRooms-v0")
    world, answers = env.unwrapped, []
    for seed in range(16):
        _, start = env.reset(seed=seed)
        box = world.box.pos[[0, 2]]
        # end the episode in another room: the answer is about the room it began in
        other = world.rooms[(envs.room_index(env, start["pos"][None])[0] + 1) % 4]
        world.agent.pos = np.array(
            [(other.min_x + other.max_x) / 2, 0.0, (other.min_z + other.max_z) / 2]
        )
        world.step_count = world.max_episode_steps - 1  # the next step is the last
        _, _, terminated, truncated, info = env.step(0)  # turning on the spot
        assert not info["ended_in_start_room"]
        assert truncated and not terminated
        rooms = envs.room_index(env, np.stack([start["pos"], box]))
        assert info["box_in_start_room"] is bool(rooms[0] == rooms[1])
        answers.append(info["box_in_start_room"])
    assert True in answers and False in answers  # both happen among 16 random layouts


def test_an_episode_end_says_whether_the_box_came_into_view(make):
    env = make("MiniWorld-FourColoredRooms-v0")
    world = env.unwrapped

    def begin_out_of_view() -> np.ndarray:
        """Reset to a start pose without the box in view; a pose in the box's room, 1 from
        its walls and as far from the box as that allows."""
        seed = next(s for s in range(100) if env.reset(seed=s) and not world._box_in_view())
        room = world.rooms[envs.room_index(env, world.box.pos[None, [0, 2]])[0]]
        corners = [np.array([x, 0.0, z]) for x in (room.min_x + 1, room.max_x - 1)
                   for z in (room.min_z + 1, room.max_z - 1)]  # fmt: skip
        assert seed >= 0
        return max(corners, key=lambda c: np.linalg.norm(c - world.box.pos))

    def stand(pos: np.ndarray, off_box: float) -> None:
        """Stand at ``pos`` turned ``off_box`` radians (left) from facing the box."""
        to_box = world.box.pos - pos
        world.agent.pos, world.agent.dir = pos, np.arctan2(-to_box[2], to_box[0]) + off_box

    def last_info(turns: int) -> dict:
        """The info of the episode's last step, after ``turns`` 15-degree left turns."""
        world.step_count = world.max_episode_steps - turns
        for _ in range(turns):
            *_, truncated, info = env.step(0)
        assert truncated
        return info

    stand(begin_out_of_view(), 0.0)  # in view at the first turn, turned away from it after
    assert last_info(turns=12)["box_seen"]
    stand(begin_out_of_view(), np.pi)  # a new episode: what the last one saw is not kept
    assert not last_info(turns=1)["box_seen"]
    far = begin_out_of_view()
    stand(-far, 0.0)  # the opposite room: facing the box, walls between
    assert not last_info(turns=1)["box_seen"]
    # the field of view's edge, 37.6 degrees from its centre (Miniworld's 60 degrees high,
    # 80 x 60 pixels): just inside, the box shows; outside by more than the box's own width
    # (its radius over the distance), it does not, nor is it counted
    half_fov = math.atan(math.tan(math.radians(30)) * 80 / 60)
    width = math.atan(world.box.radius / np.linalg.norm(world.box.pos - far))
    for off_box, seen in ((half_fov - 0.05, True), (half_fov + width + 0.05, False)):
        for side in (1, -1):
            stand(far, side * off_box)
            obs = world.render_obs()
            world.entities.remove(world.box)
            assert bool((world.render_obs() != obs).any()) is seen
            world.entities.append(world.box)
            assert world._box_in_view() is seen


def test_several_envs_in_one_process_render_their_own_world(make):
    maze, rooms = make("MiniWorld-StarMaze-v0"), make("MiniWorld-FourColoredRoomsEmpty-v0")
    maze_obs, _ = maze.reset(seed=0)
    rooms.reset(seed=0)
    np.testing.assert_array_equal(maze.unwrapped.render_obs(), maze_obs)


# ----- StarMaze -------------------------------------------------------------------------------


def test_starmaze_starts_in_the_hub_facing_the_default_range(make):
    env = make("MiniWorld-StarMaze-v0")
    hub = [HUB_OUTLINE.astype(float)]
    for seed in range(8):
        _, info = env.reset(seed=seed)
        assert envs.inside_layout(hub, info["pos"][None])[0]
        assert abs(wrap_angle(info["heading"])) <= math.pi / 4

    fixed = make("MiniWorld-StarMaze-v0", start_heading_range=(1.0, 1.0))
    assert fixed.reset(seed=0)[1]["heading"] == pytest.approx(1.0)


def test_starmaze_layout_is_inside_out(make):
    env = make("MiniWorld-StarMaze-v0")
    points = np.array([(0, 0), (0, 6.5), (0, 6.7), (5.5, 1.9), (0, -3), (3, 3)])
    np.testing.assert_array_equal(
        envs.inside_layout(env, points), [True, True, False, True, False, False]
    )


def test_room_index_names_the_wallgap_halves_and_the_gap(make):
    env = make("MiniWorld-WallGapEmpty-v0")
    points = np.array([(0, 4), (0, -4), (0, 0), (5, 0), (10, 4)])
    np.testing.assert_array_equal(envs.room_index(env, points), [0, 1, 2, -1, -1])


def test_room_index_agrees_with_the_room_an_episode_starts_in(make):
    env = make("MiniWorld-FourColoredRooms-v0")
    world = env.unwrapped
    starts = []
    for seed in range(12):
        _, info = env.reset(seed=seed)
        starts.append(envs.room_index(env, info["pos"][None])[0])
        assert starts[-1] == world._room_of(world.agent.pos)
    assert len(set(starts)) > 1  # the agent is placed in several rooms


def test_starmaze_arm_scripted_policy_reaches_the_box(make):
    env = make("MiniWorld-StarMazeArm-v0")
    _, info = env.reset(seed=5)
    np.testing.assert_allclose(env.unwrapped.box.pos, ARM_BOX_POS)
    # Walk to the middle of the hub side that opens into the box's arm, then to the box.
    waypoints = [np.array([1.54, 0.5]), ARM_BOX_POS[[0, 2]]]
    steps, reward, terminated = 0, 0.0, False
    while not terminated and steps < 400:
        delta = waypoints[0] - info["pos"]
        if len(waypoints) > 1 and np.linalg.norm(delta) < 0.5:
            waypoints.pop(0)
            continue
        error = wrap_angle(math.atan2(-delta[1], delta[0]) - info["heading"])
        action = 2 if abs(error) <= math.pi / 24 else (0 if error > 0 else 1)
        _, reward, terminated, truncated, info = env.step(action)
        steps += 1
        assert not truncated
    assert terminated, "the scripted policy did not reach the box"
    assert reward == pytest.approx(1 - 0.2 * steps / 1500)
    assert 5 < steps < 150


# ----- FourColoredRooms -----------------------------------------------------------------------


def test_generated_wall_texture_has_the_mean_colour():
    tex = paper_texture((122, 113, 95), seed=1)
    assert tex.dtype == np.uint8 and tex.shape == (128, 128, 3)
    np.testing.assert_allclose(tex.reshape(-1, 3).mean(0), (122, 113, 95), atol=0.5)
    assert 6 <= tex.reshape(-1, 3).std(0).min() <= 15
    np.testing.assert_array_equal(tex, paper_texture((122, 113, 95), seed=1))


def test_four_colored_rooms_walls_have_sixteen_distinct_colours(make):
    env = make("MiniWorld-FourColoredRoomsEmpty-v0")
    env.reset(seed=0)
    world = env.unwrapped
    means = []
    for room in world.rooms[: len(ROOMS)]:
        corners, normals = room.outline[:, [0, 2]], room.edge_norms[:, [0, 2]]
        for wall in range(4):
            # Stand 1.5 in front of a solid stretch of the wall (openings are mid-wall).
            p0, p1 = corners[wall], corners[(wall + 1) % 4]
            pos = p0 + 0.2 * (p1 - p0) + 1.5 * normals[wall]
            world.agent.pos = np.array([pos[0], 0.0, pos[1]])
            world.agent.dir = math.atan2(normals[wall][1], -normals[wall][0])
            view = world.render_obs()[20:40, 30:50].reshape(-1, 3).astype(float)
            assert view.std(0).max() < 3  # the view's centre is all wall
            means.append(view.mean(0))
    means = np.array(means)
    dist = np.linalg.norm(means[:, None] - means[None], axis=-1)
    assert dist[~np.eye(16, dtype=bool)].min() > 5


# ----- top view -------------------------------------------------------------------------------


def is_red(img):
    return (img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)


def test_top_view_extent_matches_world_coordinates(make):
    env = make("MiniWorld-StarMazeArm-v0")
    env.reset(seed=0)
    img, (min_x, max_x, min_z, max_z) = envs.top_view(env, width=320)
    height, width, _ = img.shape
    assert img.dtype == np.uint8 and width == 320
    assert (max_x - min_x) / (max_z - min_z) == pytest.approx(width / height, rel=1e-6)

    rows, cols = np.nonzero(is_red(img))
    x = min_x + (cols.mean() + 0.5) / width * (max_x - min_x)
    z = max_z - (rows.mean() + 0.5) / height * (max_z - min_z)  # row 0 is the largest z
    np.testing.assert_allclose([x, z], ARM_BOX_POS[[0, 2]], atol=0.15)

    hidden, _ = envs.top_view(env, width=320, show_box=False)
    assert not is_red(hidden).any()
    sky = hidden[0, 0]
    centre = hidden[
        round(max_z / (max_z - min_z) * height), round(-min_x / (max_x - min_x) * width)
    ]
    assert not np.array_equal(centre, sky)


# ----- headless set-up ------------------------------------------------------------------------


def test_missing_opengl_names_the_packages(monkeypatch):
    import ctypes.util

    real = ctypes.util.find_library
    monkeypatch.setattr(ctypes.util, "find_library", lambda n: None if n == "EGL" else real(n))
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    assert list(missing_libraries(headless=True)) == ["EGL"]
    assert missing_libraries(headless=False) == {}
    monkeypatch.setitem(__import__("pyglet").options, "headless", True)
    with pytest.raises(OpenGLUnavailableError, match="apt-get install libegl1 libegl-mesa0"):
        import_miniworld()


def test_fast_png_decoding_matches_pyglet():
    import pyglet
    from miniworld.utils import get_file_path

    path = get_file_path("textures", "asphalt_1", "png")
    data = pyglet.image.load(path).get_image_data()
    rgba = np.frombuffer(data.get_data("RGBA", data.width * 4), np.uint8)
    reference = rgba.reshape(data.height, data.width, 4)[::-1, :, :3]  # pyglet: bottom row first
    np.testing.assert_array_equal(png_pixels(path), reference)


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_later_resets_reuse_the_layout_and_give_what_a_fresh_env_gives(make, env_id):
    env = make(env_id)
    env.reset(seed=0)
    rooms = env.unwrapped.rooms
    for seed in (1, 2):
        obs, info = env.reset(seed=seed)
        assert all(a is b for a, b in zip(env.unwrapped.rooms, rooms, strict=True))  # reused
        fresh_obs, fresh_info = make(env_id).reset(seed=seed)
        np.testing.assert_array_equal(obs, fresh_obs)
        np.testing.assert_array_equal(info["pos"], fresh_info["pos"])
        fresh = make(env_id)
        fresh.reset(seed=seed)
        for action in (2, 2, 0, 2, 1, 2):
            np.testing.assert_array_equal(env.step(action)[0], fresh.step(action)[0])


def test_resets_resolve_no_texture_paths_after_the_first(make, monkeypatch):
    import miniworld.opengl

    env = make("MiniWorld-StarMazeArm-v0")
    first, _ = env.reset(seed=0)
    lookups = []
    resolve = miniworld.opengl.get_file_path
    monkeypatch.setattr(
        miniworld.opengl, "get_file_path", lambda *a: lookups.append(a) or resolve(*a)
    )
    again, _ = env.reset(seed=0)
    assert lookups == []  # Texture.get found every inventory in Texture.tex_paths
    np.testing.assert_array_equal(first, again)  # with the same textures


# ----- data collection ------------------------------------------------------------------------


def check_collected(path: Path, env_id: str, steps: int, starts: list[int]):
    data = np.load(path)
    assert set(dataset.FIELDS) <= set(data.files) <= {*dataset.FIELDS, *dataset.METADATA}
    assert data["observations"].shape == (steps, 60, 80, 3)
    assert data["observations"].dtype == np.uint8
    assert data["positions"].shape == (steps, 2) and data["positions"].dtype == np.float64
    assert data["headings"].shape == (steps,) and data["headings"].dtype == np.float64
    assert data["actions"].shape == (steps,) and data["actions"].dtype == np.int64
    assert data["episode_starts"].dtype == np.bool_
    np.testing.assert_array_equal(np.flatnonzero(data["episode_starts"]), starts)

    assert envs.inside_layout(envs.floor_polygons(env_id), data["positions"]).all()
    assert ((data["headings"] >= 0) & (data["headings"] < 2 * math.pi)).all()
    assert set(np.unique(data["actions"])) <= {0, 1, 2}

    # Within an episode each row follows from the previous one by its action.
    same = ~data["episode_starts"][1:]
    moved = np.linalg.norm(np.diff(data["positions"], axis=0), axis=1)[same]
    turned = np.abs(wrap_angle_array(np.diff(data["headings"])))[same]
    action = data["actions"][:-1][same]
    assert np.all(moved[action != 2] == 0) and np.all(moved[action == 2] <= 0.15 + 1e-9)
    np.testing.assert_allclose(turned[action != 2], math.pi / 12, atol=1e-9)
    np.testing.assert_allclose(turned[action == 2], 0, atol=1e-12)
    # ... and a reset jumps away from where the last episode ended.
    jumps = np.linalg.norm(np.diff(data["positions"], axis=0), axis=1)[~same]
    assert np.all(jumps > 0)


def wrap_angle_array(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_collect_writes_the_documented_file(tmp_path, capsys):
    out = tmp_path / "data" / "walk.npz"
    argv = ["--env", "MiniWorld-FourColoredRoomsEmpty-v0", "--steps", "600", "--seed", "0"]
    collect_mod.main([*argv, "--out", str(out), "--no-progress"])
    assert "steps/s per worker" in capsys.readouterr().out
    check_collected(out, "MiniWorld-FourColoredRoomsEmpty-v0", 600, [0, 250, 500])
    # no temporary files; the emptied claim file stays (removing it would race a new claim)
    assert sorted(p.name for p in out.parent.iterdir()) == [".walk.npz.claim", "walk.npz"]
    assert (out.parent / ".walk.npz.claim").read_text() == ""
    with np.load(out) as data:  # where the frames came from
        assert str(data["env_id"]) == "MiniWorld-FourColoredRoomsEmpty-v0"
        assert int(data["seed"]) == 0 and not bool(data["has_target"])

    with pytest.raises(SystemExit):
        collect_mod.main([*argv, "--out", str(out)])  # refuses to overwrite
    before = out.stat().st_mtime_ns
    collect_mod.main([*argv, "--out", str(out), "--overwrite", "--no-progress", "--seed", "1"])
    assert out.stat().st_mtime_ns != before


def test_collection_metadata_says_whether_the_box_was_placed():
    target = dataset.metadata("MiniWorld-FourColoredRooms-v0", 3)
    assert bool(target["has_target"]) and int(target["seed"]) == 3
    assert not bool(dataset.metadata("MiniWorld-StarMaze-v0", 0)["has_target"])
    assert "has_target" not in dataset.metadata("MiniWorld-Hallway-v0", 0)


def test_every_task_names_a_target_free_variant_of_its_layout():
    from experiments.registry import LAYOUTS, TASKS

    by_id = {e.id: e for e in envs.ENVS}
    assert {t.env_id for t in TASKS.values()} <= {e.id for e in envs.ENVS if e.has_target}
    for task in TASKS.values():
        free = task.layout.env_id
        assert not by_id[free].has_target
        assert by_id[free].entry_point == by_id[task.env_id].entry_point
        assert dataset.target_free_variant(task.env_id) == free
    assert {layout.env_id for layout in LAYOUTS.values()} == {
        e.id for e in envs.ENVS if not e.has_target
    }


def test_collect_with_workers_splits_into_seeded_blocks(tmp_path):
    env_id = "MiniWorld-FourColoredRoomsEmpty-v0"
    arrays, timings = collect_mod.collect(env_id, 600, seed=7, workers=2, progress=False)
    assert len(timings) == 2 and all(t.steps == 300 for t in timings)
    dataset.write_dataset(tmp_path / "w.npz", arrays)
    check_collected(tmp_path / "w.npz", env_id, 600, [0, 250, 300, 550])
    # Block 1 is what a single worker with seed 8 collects.
    single, _ = collect_mod.collect(env_id, 300, seed=8, progress=False)
    for key in dataset.FIELDS:
        np.testing.assert_array_equal(arrays[key][300:], single[key])


def test_interrupted_write_leaves_no_file(tmp_path, monkeypatch):
    arrays = {"observations": np.zeros((4, 60, 80, 3), np.uint8), "actions": np.zeros(4)}
    real = np.lib.format.write_array
    calls = []

    def interrupt(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", interrupt)
    with pytest.raises(KeyboardInterrupt):
        dataset.write_dataset(tmp_path / "x.npz", arrays)
    assert list(tmp_path.iterdir()) == []

    monkeypatch.setattr(np.lib.format, "write_array", real)
    dataset.write_dataset(tmp_path / "x.npz", arrays)
    with zipfile.ZipFile(tmp_path / "x.npz") as zf:
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
    np.testing.assert_array_equal(np.load(tmp_path / "x.npz")["actions"], arrays["actions"])


def test_baselines_table_sits_beside_the_paper_row():
    from envs.baselines import measure
    from experiments.baselines import format_table

    (result,) = measure(["MiniWorld-FourColoredRooms-v0"], episodes=2, progress=False)
    assert result.lengths.shape == (2,) and ((1 <= result.lengths) & (result.lengths <= 250)).all()
    assert "| MiniWorld-FourColoredRooms-v0 |" in format_table([result])
    assert "231 (9, 250)" in format_table([result])


def test_reading_a_dataset_needs_no_opengl(tmp_path):
    """envs registers its ids and reads datasets without importing Miniworld or pyglet's GL
    (fit_hsfa, fit_pca and analyze then run where no OpenGL context opens)."""
    import subprocess
    import sys

    data = tmp_path / "walk.npz"
    frames = np.zeros((4, 60, 80, 3), np.uint8)
    starts = np.eye(1, 4, dtype=bool)[0]
    np.savez(data, observations=frames, episode_starts=starts, positions=np.zeros((4, 2)),
             headings=np.zeros(4), actions=np.zeros(4, np.int64))  # fmt: skip
    code = f"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "miniworld" or name.startswith("pyglet.gl"):
            raise ImportError(f"{{name}} is blocked")
sys.meta_path.insert(0, Block())
import gymnasium as gym
import envs
from envs.dataset import read_dataset
walk = read_dataset({str(data)!r})
assert walk.input_shape == (3, 60, 80) and gym.spec("MiniWorld-StarMazeArm-v0") is not None
print("ok", len(envs.ENV_IDS))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-2:] == ["ok", "7"]


def test_box_views_show_the_box_and_the_same_pose_without_it():
    with_box, without = envs.box_views("MiniWorld-WallGap-v0", views=3, seed=4)
    assert with_box.shape == without.shape == (3, 60, 80, 3) and with_box.dtype == np.uint8

    def red(frames):
        return ((frames[..., 0] > 150) & (frames[..., 1] < 80)).mean(axis=(1, 2))

    assert (red(with_box) > 0.005).all() and (red(without) < 0.001).all()
    # the rest of the view is the same pose: most pixels agree
    assert ((with_box == without).all(-1).mean(axis=(1, 2)) > 0.5).all()
    with pytest.raises(ValueError, match="places no box"):
        envs.box_views("MiniWorld-WallGapEmpty-v0", views=1)
