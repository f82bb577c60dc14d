"""The noise-space env: chunk rewards are the sums of the executed steps, also at episode ends."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.finetune.latent_policy import FrozenBase
from geoalign_rl.finetune.noise_env import make_noise_env
from geoalign_rl.policy.actor import make_policy, tiny_config


@pytest.fixture(scope="module")
def base():
    torch.manual_seed(0)
    return FrozenBase(make_policy(tiny_config(), variant="rgb_only"))


def expected_chunks(length: int, k: int, episodes: int, success_at: int | None = None, mode: str = "dense",
                    penalty: float = 0.0):
    """Per-chunk (reward, done) of CountingEnv episodes (step t rewards t), chunks of k steps."""
    end = min(length, success_at) if success_at else length
    out = []
    for _ in range(episodes):
        for start in range(1, end + 1, k):
            steps = range(start, min(start + k - 1, end) + 1)
            success = [success_at is not None and t >= success_at for t in steps]
            dense = float(sum(steps))
            reward = {"dense": dense, "sparse": float(sum(success)), "both": dense + float(sum(success))}[mode]
            out.append((reward - penalty * len(steps), steps[-1] == end))
    return out


@pytest.mark.parametrize("length", [6, 7, 8])  # the episode ends at a chunk's last, first, middle step
def test_chunk_reward_is_the_sum_of_the_executed_steps(counting_env, base, length):
    env = counting_env(length=length)
    noise_env = make_noise_env(env, base, execute_steps=3)
    expected = expected_chunks(length, 3, episodes=2)
    td = noise_env.rollout(len(expected), break_when_any_done=False)
    rewards = td[keys.NEXT, keys.REWARD].flatten().tolist()
    dones = td[keys.NEXT, keys.DONE].flatten().tolist()
    assert list(zip(rewards, dones)) == expected
    assert sum(rewards) == sum(env.rewards)  # every executed step counted once, none invented
    assert len(env.rewards) == 2 * length  # no step beyond the episode end
    # The outer next observation after a partial chunk is the episode's last one, with its own features.
    last = td[keys.NEXT][dones.index(True)]
    fresh = base.features(last.select(*base.actor.in_keys, strict=False).unsqueeze(0))
    torch.testing.assert_close(last[keys.LATENT_OBSERVATION], fresh[keys.LATENT_OBSERVATION][0])
    torch.testing.assert_close(last[keys.STATE], env.states[length - 1])  # the first episode's last step


@pytest.mark.parametrize("mode", ["sparse", "both"])
def test_sparse_and_both_rewards(counting_env, base, mode):
    noise_env = make_noise_env(counting_env(length=9, success_at=5), base, execute_steps=3, reward=mode)
    expected = expected_chunks(9, 3, episodes=1, success_at=5, mode=mode)
    td = noise_env.rollout(len(expected))
    assert list(zip(td[keys.NEXT, keys.REWARD].flatten().tolist(), td[keys.NEXT, keys.DONE].flatten().tolist())) == expected
    assert bool(td[keys.NEXT, keys.TERMINATED][-1])


@pytest.mark.parametrize("mode", ["dense", "sparse"])
def test_the_step_penalty_is_paid_on_every_executed_step(counting_env, base, mode):
    # Success at step 5, chunks of 3: the second chunk runs 2 steps, so it pays the penalty twice.
    noise_env = make_noise_env(counting_env(length=9, success_at=5), base, execute_steps=3, reward=mode,
                               step_penalty=0.25)
    expected = expected_chunks(9, 3, episodes=1, success_at=5, mode=mode, penalty=0.25)
    td = noise_env.rollout(len(expected))
    assert list(zip(td[keys.NEXT, keys.REWARD].flatten().tolist(), td[keys.NEXT, keys.DONE].flatten().tolist())) == expected
    if mode == "sparse":
        assert [r for r, _ in expected] == [-0.75, 0.5]  # 3 and 2 steps of time cost, then the success
    with pytest.raises(ConfigError, match="step_penalty=-1.0 is invalid: expected a number >= 0"):
        make_noise_env(counting_env(), base, step_penalty=-1.0)


def test_specs_and_latent_action(counting_env, base):
    noise_env = make_noise_env(counting_env(length=5), base, noise_bound=0.5)
    check_env_specs(noise_env)
    spec = noise_env.full_action_spec[keys.LATENT_ACTION]
    assert spec.shape == (base.latent_dim,) and float(spec.space.high.max()) == 0.5
    assert noise_env.execute_steps == base.config.replan_every


def test_chunk_uses_the_given_noise(counting_env, base):
    td = counting_env(length=5).reset()
    base.features(td)
    a = base.chunk(td, torch.zeros(base.latent_dim))
    b = base.chunk(td, torch.ones(base.latent_dim))
    torch.testing.assert_close(a, base.chunk(td, torch.zeros(base.latent_dim)))
    assert not torch.allclose(a, b)


def test_refuses_batched_envs_and_bad_execute_steps(counting_env, base):
    from torchrl.envs import SerialEnv

    with pytest.raises(ConfigError, match="unbatched"):
        make_noise_env(SerialEnv(2, counting_env), base)
    with pytest.raises(ConfigError, match="execute_steps=9"):
        make_noise_env(counting_env(), base, execute_steps=9)


def test_a_base_with_an_object_pose_readout_runs_in_the_noise_env(counting_env):
    """The frozen base hands its head the state and the predicted poses (HEAD_STATE), in its observation too."""
    torch.manual_seed(0)
    actor = make_policy(tiny_config(object_pose_dim=4), variant="rgb_only")
    pose_base = FrozenBase(actor)
    cfg = actor.config
    assert pose_base.obs_dim == cfg.state_dim + 4 + cfg.d_v and pose_base.feature_keys[0] == keys.HEAD_STATE
    td = make_noise_env(counting_env(length=6), pose_base, execute_steps=3).rollout(2, break_when_any_done=False)
    assert td[keys.LATENT_OBSERVATION].shape[-1] == pose_base.obs_dim
    assert torch.isfinite(td[keys.NEXT, keys.REWARD]).all()
