"""experiments.runs.episodes: evaluation episodes seeded by their index, played N at a time."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO

import envs
from envs.baselines import random_episode_lengths
from experiments.runs import episodes
from experiments.runs.episodes import episode_env, play_episodes, random_baseline

ENV = "MiniWorld-StarMazeArm-v0"


def _play(agent, seeds, n_envs, workers=0, deterministic=False, env_id=ENV):
    env = episode_env(env_id, seeds, n_envs=n_envs, workers=workers)
    try:
        return play_episodes(agent, env, seeds, deterministic=deterministic)
    finally:
        env.close()


@pytest.fixture(scope="module")
def agent():
    """An untrained PPO on raw pixels: its episodes end at different steps (seeds 7, 8)."""
    env = episode_env(ENV, [0], n_envs=1, workers=0)
    yield PPO("MlpPolicy", env, seed=0, device="cpu")
    env.close()


def test_the_episodes_do_not_depend_on_how_many_environments_play_them(agent):
    seeds = [7, 8, 4]  # episodes of 204, 158 and 247 steps (seed 1000's runs to 1500)
    one = _play(agent, seeds, n_envs=1)
    # two environments in two worker processes: environment 0 plays seeds 7 and 4
    two = _play(agent, seeds, n_envs=2, workers=2)
    assert one.lengths.tolist() == two.lengths.tolist()
    assert one.counts.tolist() == two.counts.tolist()
    assert one.counts.sum() == one.lengths.sum()  # every step of every counted episode, no more
    assert len(set(one.lengths.tolist())) > 1  # the episodes differ: the seeds reached them
    # where each ended: the same whichever environment played it, and not where it began
    np.testing.assert_array_equal(one.end_positions, two.end_positions)
    assert one.ended_in_start_room.tolist() == two.ended_in_start_room.tolist()
    env = gym.make(ENV)
    starts, boxes = [], []
    for seed in seeds:
        starts.append(env.reset(seed=seed)[1]["pos"])
        boxes.append(env.unwrapped.box.pos[[0, 2]])
    rooms = envs.room_index(env, np.array(starts + boxes))
    env.close()
    home = rooms[: len(seeds)] == rooms[len(seeds) :]  # the box in the room the agent began in
    assert one.box_in_start_room.tolist() == two.box_in_start_room.tolist() == home.tolist()
    assert one.summary(["l", "r", "f"])["box_in_start_room"] == home.tolist()
    assert one.box_seen is not None and one.box_seen.tolist() == two.box_seen.tolist()
    assert one.summary(["l", "r", "f"])["box_seen"] == one.box_seen.tolist()
    assert not np.allclose(one.end_positions, starts)
    assert one.summary(["l", "r", "f"])["end_positions"] == np.round(one.end_positions, 3).tolist()


def test_actions_are_drawn_by_their_probabilities_or_the_most_likely():
    probs = np.array([0.2, 0.5, 0.3])
    rng = np.random.default_rng(0)
    drawn = np.bincount([episodes._act(rng, probs, False) for _ in range(4000)], minlength=3)
    assert np.abs(drawn / 4000 - probs).max() < 0.03
    assert {episodes._act(rng, probs, True) for _ in range(10)} == {1}


def test_other_seeds_give_other_episodes(agent):
    fcr = "MiniWorld-FourColoredRooms-v0"  # episodes of at most 250 steps
    ends = [_play(agent, seeds, 2, env_id=fcr).end_positions for seeds in ([7, 8], [17, 18])]
    assert not np.allclose(*ends)


def test_the_random_policy_plays_the_episodes_of_envs_baselines():
    seeds = [8, 5]
    played = _play(None, seeds, n_envs=2)
    lengths, counts = played.lengths, played.counts
    assert lengths.tolist() == random_episode_lengths(ENV, seeds).tolist()
    assert counts.sum() == lengths.sum() and (abs(counts / counts.sum() - 1 / 3) < 0.1).all()


def test_the_random_baseline_is_computed_once_and_read_back(tmp_path, monkeypatch):
    first, path = random_baseline(ENV, 8, 1, tmp_path, n_envs=1)
    assert path.parent == tmp_path and json.loads(path.read_text())["lengths"] == [386]

    def no_play(*args, **kwargs):
        raise AssertionError("the cached baseline should have been read")

    monkeypatch.setattr(episodes, "play_episodes", no_play)
    again, same = random_baseline(ENV, 8, 1, tmp_path, n_envs=1)
    assert same == path and again.lengths.tolist() == first.lengths.tolist()
    assert again.counts.tolist() == first.counts.tolist()
    # a hand-edited file whose lengths disagree with its action counts or seed is not read
    saved = json.loads(path.read_text())
    for edit in ({"lengths": [7]}, {"lengths": [7, 9]}, {"seed": 9}, {"counts": [0.5, 1, 2]}):
        path.write_text(json.dumps(saved | edit))
        with pytest.raises(AssertionError, match="should have been read"):
            random_baseline(ENV, 8, 1, tmp_path, n_envs=1)
    # a damaged file, or one of other environment code, is not read
    path.write_text("{not json")
    with pytest.raises(AssertionError, match="should have been read"):
        random_baseline(ENV, 8, 1, tmp_path, n_envs=1)
    monkeypatch.setattr(episodes, "_envs_version", lambda: "other")
    with pytest.raises(AssertionError, match="should have been read"):
        random_baseline(ENV, 8, 1, tmp_path, n_envs=1)


def test_the_cache_file_is_rewritten_when_damaged(tmp_path):
    _, path = random_baseline(ENV, 8, 1, tmp_path, n_envs=1)
    path.write_text("{not json")
    result, again = random_baseline(ENV, 8, 1, tmp_path, n_envs=1)
    assert again == path and json.loads(path.read_text())["lengths"] == result.lengths.tolist()


def test_a_constant_episode_length_counts_every_step():
    seeds = [3, 4]
    env = episode_env("MiniWorld-WallGapEmpty-v0", seeds, n_envs=2, workers=0)  # no target
    played = play_episodes(None, env, seeds)
    env.close()
    assert played.lengths.tolist() == [300, 300] and played.counts.sum() == 600


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="n_envs must be at least 1"):
        episode_env(ENV, [1], n_envs=0)


class _Counting(gym.Env):
    """Episodes of 3 steps; counts the resets and steps it was asked for."""

    observation_space = gym.spaces.Box(0, 10, (1,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self):
        self.resets, self.steps, self.t = [], 0, 0

    def reset(self, *, seed=None, options=None):
        self.resets.append(seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        self.steps, self.t = self.steps + 1, self.t + 1
        return np.array([self.t], np.float32), 0.0, self.t == 3, False, {}


def test_an_environment_with_no_episode_left_parks(tmp_path):
    inner = _Counting()
    counter = episodes.EpisodeCounter(tmp_path / "next", start=1)
    env = episodes.EpisodeSeeds(inner, [11, 12], first=0, counter=counter)
    env.reset()
    infos = [env.step(0)[4] for _ in range(3)]
    assert infos[-1]["next_episode"] == 1 and inner.resets == [11]
    env.reset()
    infos = [env.step(0)[4] for _ in range(3)]
    assert infos[-1]["next_episode"] == -1 and inner.resets == [11, 12]  # all begun
    obs, _ = env.reset()
    for _ in range(5):
        assert env.step(0)[0] is obs  # parked: its last observation, no step, no reset
    assert inner.steps == 6 and inner.resets == [11, 12]


def test_the_evaluation_counts_episodes_at_the_limit_that_ended_where_they_began():
    from experiments.evaluate import stuck_line
    from experiments.reporting.records import PolicyEpisodes

    episodes = PolicyEpisodes(mean=216.7, lengths=[300, 50, 300], ended_in_start_room=[1, 0, 0])
    assert stuck_line(episodes, "MiniWorld-WallGap-v0") == (
        "2 of 3 episodes ran to the 300-step limit; 1 of them ended in the room they began in"
    )
    assert stuck_line(episodes, "MiniWorld-StarMazeArm-v0") == ""  # none at its 1500 steps
    assert stuck_line(PolicyEpisodes(mean=300.0, lengths=[300]), "MiniWorld-WallGap-v0") == ""
    boxed = dataclasses.replace(episodes, box_in_start_room=[1, 0, 1])  # the one that stayed had it
    assert stuck_line(boxed, "MiniWorld-WallGap-v0").endswith(
        "1 of them ended in the room they began in, 0 of those with the box in another room"
    )
    seen = dataclasses.replace(boxed, box_seen=[1, 0, 1])  # both that ran out saw it
    assert stuck_line(seen, "MiniWorld-WallGap-v0").endswith(
        "0 of those with the box in another room; the box came into view in 2 of the 2"
    )
