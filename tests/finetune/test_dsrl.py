"""End-to-end DSRL runs on a tiny base policy and the counting env: frozen parts, learning, resume."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
import torch
from safetensors.torch import load_file

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.evaluation import evaluate
from geoalign_rl.finetune.config import FinetuneConfig
from geoalign_rl.finetune.dsrl import DSRLTrainer, load_finetuned_policy
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import save_policy
from geoalign_rl.policy.replanning import ReplanningPolicy


@pytest.fixture
def base_dir(tmp_path):
    torch.manual_seed(0)
    return save_policy(make_policy(tiny_config(), variant="rgb_only"), tmp_path / "base")


def trainer(base_dir, run, counting_env, **overrides):
    cfg = FinetuneConfig.from_preset("tiny", **{"total_transitions": 16, **overrides})
    return DSRLTrainer(base_dir, run, cfg, env_factory=lambda: counting_env(length=7, success_at=6), show_progress=False)


def snapshot(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


@pytest.mark.parametrize("algorithm", ["sac", "ppo"])
def test_updates_change_the_noise_policy_and_nothing_frozen(base_dir, tmp_path, counting_env, algorithm):
    t = trainer(base_dir, tmp_path / "run", counting_env, algorithm=algorithm)
    latent_before, loss_before = snapshot(t.actor), snapshot(t.loss)
    result = t.train()
    assert result["transitions"] == 16 and result["updates"] > 0
    frozen = load_file(str(base_dir / "model.safetensors"))
    after = t.base.actor.state_dict()
    assert sorted(after) == sorted(frozen)
    for name, value in frozen.items():  # encoders, flow head, processors: bit-identical
        assert torch.equal(after[name], value), name
    assert all(not p.requires_grad for p in t.base.parameters())
    changed = [k for k, v in snapshot(t.actor).items() if not torch.equal(v, latent_before[k])]
    assert changed, "the noise policy did not change"
    critic = [k for k, v in snapshot(t.loss).items() if "actor" not in k and not torch.equal(v, loss_before[k])]
    assert critic, "the critics did not change"


def test_interrupted_run_resumes_where_it_stopped(base_dir, tmp_path, counting_env, monkeypatch):
    run = tmp_path / "run"
    t = trainer(base_dir, run, counting_env)
    record = DSRLTrainer._record

    def interrupt_at_12(self, batch, stats):  # SIGTERM (kill, timeout, preemption) is handled like Ctrl-C
        record(self, batch, stats)
        if self.transitions >= 12:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)  # the handler raises here

    monkeypatch.setattr(DSRLTrainer, "_record", interrupt_at_12)
    handler = signal.getsignal(signal.SIGTERM)
    result = t.train()
    assert result["interrupted"] and result["transitions"] == 12
    assert signal.getsignal(signal.SIGTERM) is handler  # restored after the run
    saved_updates, saved_loss = t.updates, snapshot(t.loss)
    monkeypatch.setattr(DSRLTrainer, "_record", record)

    again = trainer(base_dir, run, counting_env)
    assert again.load()
    assert (again.transitions, again.updates, len(again.buffer)) == (12, saved_updates, 12)
    for k, v in snapshot(again.loss).items():
        assert torch.equal(v, saved_loss[k]), k
    result = trainer(base_dir, run, counting_env).train()
    assert result["resumed"] and result["transitions"] == 16 and result["updates"] > saved_updates
    rows = [r for r in (run / "scalars.csv").read_text().splitlines()[1:]]
    assert [int(r.split(",")[0]) for r in rows] == [4, 8, 12, 16]  # no row counted twice
    assert trainer(base_dir, run, counting_env, total_transitions=20).train()["transitions"] == 20  # extended
    with pytest.raises(ConfigError, match="other settings"):
        trainer(base_dir, run, counting_env, noise_bound=1.0)
    other = save_policy(make_policy(tiny_config(), variant="rgb_only"), tmp_path / "other")  # same config, new weights
    with pytest.raises(ConfigError, match="is not the base policy"):
        trainer(other, run, counting_env)


def test_finetuned_policy_evaluates_deterministically(base_dir, tmp_path, counting_env):
    t = trainer(base_dir, tmp_path / "run", counting_env)
    t.train()
    policy = load_finetuned_policy(tmp_path / "run")
    for k, v in t.actor.state_dict().items():
        assert torch.equal(policy.latent_actor.state_dict()[k], v), k
    meta = json.loads((tmp_path / "run" / "latent_policy" / "config.json").read_text())
    assert policy.execute_steps == meta["execute_steps"] == 2
    runs = [evaluate(counting_env(length=7, success_at=6), ReplanningPolicy(policy, policy.execute_steps),
                     num_episodes=2, seed=3) for _ in range(2)]
    assert [r.episode_return for r in runs[0]] == [r.episode_return for r in runs[1]]
    assert [r.seed for r in runs[0]] == [3, 4] and all(r.success for r in runs[0])
    # The learned noise is what drives the chunk: a different noise policy gives different actions.
    td = counting_env(length=7).reset()
    chunk = policy(td.clone())[keys.ACTION_CHUNK]
    with torch.no_grad():
        for p in policy.latent_actor.parameters():
            p.add_(0.5)
    assert not torch.allclose(chunk, policy(td.clone())[keys.ACTION_CHUNK])


def test_evaluations_write_a_before_after_table(base_dir, tmp_path, counting_env):
    t = trainer(base_dir, tmp_path / "run", counting_env, total_transitions=8, eval_every=8, eval_episodes=2)
    result = t.train()
    assert result["base"]["episodes"] == 2 and result["last_eval"]["episodes"] == 2
    table = (tmp_path / "run" / "eval" / "results.md").read_text()
    assert "| base |" in table and "| t0000008 |" in table


def test_sac_on_aloha_with_a_geometry_policy(tmp_path):
    """A real task env (ALOHA transfer cube, one 28x28 camera) and the full geoalign variant (frozen GEP)."""
    torch.manual_seed(0)
    cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, horizon=4, replan_every=4,
                      gep={"num_views": 1}, processor={"relative_action_dims": ()})
    base_dir = save_policy(make_policy(cfg, variant="geoalign"), tmp_path / "base")
    ft = FinetuneConfig.from_preset("tiny", total_transitions=8, frames_per_batch=4, warmup_transitions=4, batch_size=4)
    t = DSRLTrainer(base_dir, tmp_path / "run", ft, task="aloha/transfer_cube", env_overrides={"max_episode_steps": 12},
                    show_progress=False)
    latent_before = snapshot(t.actor)
    result = t.train()
    assert result["transitions"] == 8 and result["updates"] > 0
    frozen = load_file(str(base_dir / "model.safetensors"))
    after = t.base.actor.state_dict()
    assert any(k.startswith("module.gep.") for k in frozen)
    for name, value in frozen.items():
        assert torch.equal(after[name], value), name
    assert any(not torch.equal(v, latent_before[k]) for k, v in snapshot(t.actor).items())
    # 8 chunks of 4 steps in episodes of 12: the RL episodes of seeds 0, 1, 2, which a held-out evaluation must miss
    from geoalign_rl.finetune.dsrl import read_training_seeds

    assert read_training_seeds(tmp_path / "run") == {"aloha/transfer_cube": {0, 1, 2}}


def test_sac_on_a_state_only_oracle_policy(tmp_path):
    """A state-only base (no camera; ManiSkill PushCube's oracle state, nothing rendered) through the
    collector: with no camera the env serves no empty image entry, which TorchRL's step bookkeeping dropped
    where an episode ended inside a chunk, and the collector's stacking then refused."""
    pytest.importorskip("mani_skill")
    torch.manual_seed(0)
    cfg = tiny_config(variant="rgb_only", camera_names=(), state_dim=21, action_dim=7, horizon=8, replan_every=8,
                      oracle_state=True, processor={"relative_action_dims": ()})
    base_dir = save_policy(make_policy(cfg), tmp_path / "base")
    ft = FinetuneConfig.from_preset("tiny", total_transitions=8, frames_per_batch=4, warmup_transitions=4, batch_size=4)
    t = DSRLTrainer(base_dir, tmp_path / "run", ft, task="maniskill/PushCube-v1", env_overrides={"max_episode_steps": 12},
                    show_progress=False)  # episodes end inside their second chunk
    result = t.train()
    assert result["transitions"] == 8 and result["updates"] > 0


def test_evaluation_seeds_among_the_base_policys_demonstrations_are_refused(tmp_path):
    """Fine-tuning evaluates on eval_seed..: seeds the base policy's demonstrations used would not be a
    held-out score, so the run refuses them before anything is written."""
    from geoalign_rl.config import ConfigError

    base = save_policy(make_policy(tiny_config(), variant="rgb_only"), tmp_path / "base",
                       demo_seeds={"aloha/transfer_cube": set(range(0, 1010))})
    ft = FinetuneConfig.from_preset("tiny", eval_seed=1000, eval_episodes=20)
    with pytest.raises(ConfigError, match=r"eval_seed=1000 is invalid: its seeds 1000-1019 of aloha/transfer_cube "
                                          r"include 10 seeds .*--eval-seed 1010"):
        DSRLTrainer(base, tmp_path / "run", ft, task="aloha/transfer_cube", show_progress=False)
    assert not (tmp_path / "run").exists()
