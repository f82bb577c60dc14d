"""Distributed evaluation: 4 episodes over 2 workers (Ray tasks; a submitit job array run locally)
give the same per-seed records as one worker, and the shards' logs merge with each episode once."""

from __future__ import annotations

import functools

import pytest

from geoalign_rl.cli import main
from geoalign_rl.distributed_evaluation import evaluate_shard, run_shards
from geoalign_rl.evaluation_job import EvaluationJob
from geoalign_rl.policy.actor import TINY_COMPONENTS
from geoalign_rl.reporting.episode_log import merge_logs
from geoalign_rl.training.behavior_cloning import train_policy
from geoalign_rl.training.config import TrainConfig

pytest.importorskip("ray", reason="the distributed extra: pip install 'geoalign-rl[distributed]'")
pytest.importorskip("submitit", reason="the distributed extra: pip install 'geoalign-rl[distributed]'")

TASK = "aloha/plate_top"


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory, aloha_shaped_store):
    """A tiny policy trained for one step on three ALOHA-shaped episodes (of TASK)."""
    root = aloha_shaped_store
    cfg = TrainConfig.from_preset("tiny", steps=1)
    return train_policy(root, tmp_path_factory.mktemp("run"), train_config=cfg, show_progress=False, **TINY_COMPONENTS)


def argv(policy_dir, out):
    return ["eval", "--ckpt", str(policy_dir), "--task", TASK, "--episodes", "4", "--seed", "10", "--max-steps", "3",
            "--out", str(out)]


def per_seed(out):
    """seed -> what must not depend on the worker (wall times do)."""
    records = merge_logs(sorted(out.glob("episodes*.jsonl")))
    assert sorted(r["seed"] for r in records) == [10, 11, 12, 13]  # each episode once
    return {r["seed"]: (r["task"], r["success"], r["steps"], pytest.approx(r["episode_return"], rel=1e-4, abs=1e-7))
            for r in records}


@pytest.fixture(scope="module")
def one_worker(policy_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("one_worker")
    assert main(argv(policy_dir, out)) == 0
    return per_seed(out)


def test_ray_two_workers_match_one_worker(policy_dir, one_worker, tmp_path):
    out = tmp_path / "ray"
    assert main(argv(policy_dir, out) + ["--workers", "2", "--engine", "ray"]) == 0
    shards = sorted(p.name for p in out.glob("episodes*.jsonl"))
    assert shards == ["episodes.shard-0-of-2.jsonl", "episodes.shard-1-of-2.jsonl"]
    assert per_seed(out) == one_worker
    assert "4 episodes" in (out / "results.md").read_text()
    # A rerun resumes the shards' logs: nothing is run or counted twice.
    assert main(argv(policy_dir, out) + ["--workers", "2", "--engine", "ray"]) == 0
    assert sum(len(p.read_text().splitlines()) for p in out.glob("episodes*.jsonl")) == 4


def test_submitit_array_matches_one_worker(policy_dir, one_worker, tmp_path):
    """The Slurm route's job array, run by submitit's LocalExecutor (no Slurm here)."""
    out = tmp_path / "submitit"
    job = EvaluationJob(out=out, tasks=(TASK,), checkpoint=policy_dir, episodes=4, seed=10, max_steps=3)  # as argv's flags
    codes = run_shards(functools.partial(evaluate_shard, job), 2, engine="slurm", folder=out / "slurm",
                       slurm_cluster="local")
    assert codes == [0, 0]
    assert per_seed(out) == one_worker


def test_bad_engine_settings_fail_clearly(policy_dir, tmp_path, monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(RuntimeError, match="needs Slurm"):
        run_shards(divmod, 2, engine="slurm", folder=tmp_path)
    with pytest.raises(ValueError, match="engine='spark' is invalid"):
        run_shards(divmod, 2, engine="spark")
    with pytest.raises(SystemExit, match="drop --shard"):
        main(argv(policy_dir, tmp_path) + ["--workers", "2", "--shard", "1/2"])
