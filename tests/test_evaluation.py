"""The evaluation function: whole episodes, each seed once, in order; deterministic; batched envs."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, SerialEnv
from torchrl.envs.utils import check_env_specs

from geoalign_rl import keys
from geoalign_rl.tasks import make_batched_env, make_env
from geoalign_rl.evaluation import EvaluationConfig, evaluate, summarize


class SeedLengthEnv(EnvBase):
    """Toy env whose episode reset with seed s lasts 1 + s % 3 steps; counts every step it takes."""

    def __init__(self):
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite(
            {keys.SEED: Unbounded(shape=(1,), dtype=torch.int64), keys.SUCCESS: Categorical(2, shape=(1,), dtype=torch.bool)}
        )
        self.action_spec = Bounded(-1, 1, shape=(1,))
        self.reward_spec = Unbounded(shape=(1,))
        self.done_spec = Composite(
            {k: Categorical(2, shape=(1,), dtype=torch.bool) for k in (keys.DONE, keys.TERMINATED, keys.TRUNCATED)}
        )
        self.seed_, self.t, self.total_steps = -1, 0, 0

    def _reset(self, td=None, **kwargs):
        self.seed_ = int(td[keys.SEED]) if td is not None and keys.SEED in td.keys() else -1
        self.t = 0
        false = torch.zeros(1, dtype=torch.bool)
        return TensorDict({keys.SEED: torch.tensor([self.seed_]), keys.SUCCESS: false, keys.DONE: false,
                           keys.TERMINATED: false, keys.TRUNCATED: false})

    def _step(self, td):
        self.t += 1
        self.total_steps += 1
        done = torch.tensor([self.t >= 1 + self.seed_ % 3])
        return TensorDict({keys.SEED: torch.tensor([self.seed_]), keys.SUCCESS: done & (self.seed_ % 2 == 0),
                           keys.REWARD: torch.ones(1), keys.DONE: done, keys.TERMINATED: done,
                           keys.TRUNCATED: torch.zeros(1, dtype=torch.bool)})

    def _set_seed(self, seed):
        pass


def test_each_scheduled_seed_is_one_whole_episode_on_a_batched_env():
    env = SerialEnv(2, SeedLengthEnv)
    records = evaluate(env, None, num_episodes=7, seed=10, task="toy")
    assert [r.seed for r in records] == list(range(10, 17))
    for r in records:
        assert r.steps == 1 + r.seed % 3 and r.episode_return == r.steps  # no step after done counted
        assert r.success == (r.seed % 2 == 0) and r.task == "toy" and r.wall_time >= 0
        assert r.max_reward == 1.0  # the peak per-step reward
    assert summarize(records)["episodes"] == 7
    env.close()


def _state_policy(env):
    """A deterministic policy: hold the current joint state with a fixed offset."""
    offset = nn.Linear(14, 14, bias=True)
    nn.init.eye_(offset.weight)
    nn.init.constant_(offset.bias, 0.05)
    return TensorDictModule(offset, in_keys=[keys.STATE], out_keys=[keys.ACTION])


def test_aloha_random_policy_three_cameras_four_episodes():
    env = make_env("aloha/transfer_cube", image_size=32, max_episode_steps=5)
    assert len(env.camera_names) == 3
    records = evaluate(env, None, num_episodes=4, seed=0, task="aloha/transfer_cube")
    assert [r.seed for r in records] == [0, 1, 2, 3]
    assert all(1 <= r.steps <= 5 for r in records)
    env.close()


def test_same_seed_same_episodes_for_any_number_of_sub_envs():
    single = make_env("aloha/transfer_cube", image_size=16, cameras=("cam_high",), max_episode_steps=6)
    with torch.no_grad():
        a = evaluate(single, _state_policy(single), num_episodes=3, seed=5)
        b = evaluate(single, _state_policy(single), num_episodes=3, seed=5)
    single.close()
    batched = make_batched_env(
        "aloha/transfer_cube", 2, parallel=False, image_size=16, cameras=("cam_high",), max_episode_steps=6
    )
    with torch.no_grad():
        c = evaluate(batched, _state_policy(batched), num_episodes=3, seed=5)
    batched.close()
    key = [(r.seed, r.steps, r.success, round(r.episode_return, 5)) for r in a]
    assert key == [(r.seed, r.steps, r.success, round(r.episode_return, 5)) for r in b]
    assert key == [(r.seed, r.steps, r.success, round(r.episode_return, 5)) for r in c]
    assert len({r.episode_return for r in a}) > 1  # the seeds gave different scenes


def test_parallel_env_evaluation_and_attributes():
    env = make_batched_env("aloha/transfer_cube", 2, image_size=16, cameras=("cam_high",), max_episode_steps=3)
    try:
        assert env.camera_names == ("cam_high",) and env.action_dim == 14 and env.batch_size == (2,)
        check_env_specs(env)
        records = evaluate(env, None, num_episodes=3, seed=0)
        assert [(r.seed, r.steps) for r in records] == [(0, 3), (1, 3), (2, 3)]
    finally:
        env.close()


def test_config_checks():
    assert EvaluationConfig.from_preset("paper").num_episodes == 20
    with pytest.raises(ValueError, match="num_episodes"):
        EvaluationConfig(num_episodes=0)


def test_explicit_seeds_and_records_as_they_end():
    """A resumed evaluation runs exactly the seeds its log lacks and hears of each episode at once."""
    env = SerialEnv(2, SeedLengthEnv)
    heard = []
    records = evaluate(env, None, seeds=[3, 7, 4], task="toy", on_record=heard.append)
    assert sorted(r.seed for r in records) == [3, 4, 7]
    assert sorted(r.seed for r in heard) == [3, 4, 7] and len(heard) == 3
    assert evaluate(env, None, seeds=[], task="toy") == []
    with pytest.raises(ValueError, match="duplicates"):
        evaluate(env, None, seeds=[1, 1], task="toy")


class CrashingEnv(SeedLengthEnv):
    """Raises KeyboardInterrupt (Ctrl-C) on its `at`-th step."""

    at = 6

    def _step(self, td):
        if self.total_steps + 1 == self.at:
            raise KeyboardInterrupt
        return super()._step(td)


def test_interrupted_evaluation_resumes_without_counting_twice(tmp_path):
    from geoalign_rl.evaluation import evaluate_to_log
    from geoalign_rl.reporting.episode_log import EpisodeLog, merge_logs

    log = tmp_path / "episodes.jsonl"
    with pytest.raises(KeyboardInterrupt):
        evaluate_to_log(CrashingEnv(), None, log, task="toy", num_episodes=6, seed=0)
    partial = EpisodeLog(log).records()
    assert 0 < len(partial) < 6
    env = SeedLengthEnv()
    records = evaluate_to_log(env, None, log, task="toy", num_episodes=6, seed=0, extra={"variant": "v"})
    assert [r["seed"] for r in records] == list(range(6))
    assert sorted(r["seed"] for r in EpisodeLog(log).records()) == list(range(6))  # once each
    assert env.total_steps == sum(1 + s % 3 for s in range(len(partial), 6))  # finished ones not rerun

    shards = [tmp_path / f"shard{i}.jsonl" for i in range(2)]
    for i, path in enumerate(shards):
        evaluate_to_log(SeedLengthEnv(), None, path, task="toy", num_episodes=6, seed=0, shard=(i, 2))
    merged = merge_logs(shards)
    assert [(r["seed"], r["success"], r["steps"]) for r in merged] == [(r["seed"], r["success"], r["steps"]) for r in records]


def test_an_interrupted_batched_evaluation_resumes_without_counting_twice(tmp_path):
    """Two sub-envs, Ctrl-C while both are in an episode: the ended episodes are in the log, the rest run once."""
    from geoalign_rl.evaluation import evaluate_to_log
    from geoalign_rl.reporting.episode_log import EpisodeLog

    log = tmp_path / "episodes.jsonl"
    with pytest.raises(KeyboardInterrupt):
        evaluate_to_log(SerialEnv(2, CrashingEnv), None, log, task="toy", num_episodes=9, seed=0)
    partial = sorted(r["seed"] for r in EpisodeLog(log).records())
    assert 0 < len(partial) < 9
    env = SerialEnv(2, SeedLengthEnv)
    records = evaluate_to_log(env, None, log, task="toy", num_episodes=9, seed=0)
    assert sorted(r["seed"] for r in records) == list(range(9))  # in the order they ended
    assert sorted(r["seed"] for r in EpisodeLog(log).records()) == list(range(9))  # once each
    assert all(r["steps"] == 1 + r["seed"] % 3 for r in records)  # whole episodes
    env.close()
