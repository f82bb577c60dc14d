"""The evaluation job: bad values are one clear line, a job reaches the workers whole, and the CLI and
the ablation, given the same job, write the same episode log."""

from __future__ import annotations

import dataclasses
import functools
import json
import pickle

import pytest
import torch

from geoalign_rl.config import ConfigError
from geoalign_rl.distributed_evaluation import evaluate_shard
from geoalign_rl.evaluation_job import EvaluationJob

TASK = "aloha/plate_top"


def _job(**changes) -> EvaluationJob:
    return EvaluationJob(**{"out": "eval", "tasks": (TASK,), **changes})


@pytest.mark.parametrize("changes, field, value", [
    ({"tasks": ()}, "tasks", ()),
    ({"episodes": 0}, "episodes", 0),
    ({"episodes": True}, "episodes", True),
    ({"seed": -1}, "seed", -1),
    ({"shard": (2, 2)}, "shard", (2, 2)),
    ({"replan_every": 0}, "replan_every", 0),
    ({"max_steps": -3}, "max_steps", -3),
    ({"ensemble_decay": float("nan")}, "ensemble_decay", float("nan")),
    ({"initial_noise": "uniform"}, "initial_noise", "uniform"),
    ({"num_envs": 0}, "num_envs", 0),
    ({"skip_unread_frames": 1}, "skip_unread_frames", 1),
    ({"record": 1}, "record", 1),  # without a checkpoint
    ({"checkpoint": "a", "finetuned": "b"}, "finetuned", "b"),
    ({"log_name": "a/b"}, "log_name", "a/b"),
    ({"allow_demo_seeds": 1}, "allow_demo_seeds", 1),
], ids=lambda v: v if isinstance(v, str) else None)
def test_a_bad_value_is_one_line_naming_it(changes, field, value):
    with pytest.raises(ConfigError) as info:
        _job(**changes)
    message = str(info.value)
    assert len(message.splitlines()) == 1
    shown = repr(value) if field != "finetuned" else "PosixPath('b')"
    assert message.startswith(f"EvaluationJob.{field}={shown} is invalid: expected "), message


def test_a_job_normalizes_its_values_and_names_its_log():
    job = _job(tasks=[TASK], checkpoint="runs/policy", shard=[1, 2])
    assert job.tasks == (TASK,) and job.shard == (1, 2) and str(job.checkpoint) == "runs/policy"
    assert job.log_path.as_posix() == "eval/episodes.shard-1-of-2.jsonl"
    assert _job(log_name="episodes.rgb_only").log_path.as_posix() == "eval/episodes.rgb_only.jsonl"


@pytest.mark.parametrize("dumps, loads", [(pickle.dumps, pickle.loads), ("cloudpickle", "cloudpickle")],
                         ids=["pickle", "cloudpickle"])
def test_a_job_reaches_the_workers_whole(dumps, loads):
    """What Ray and submitit ship to a worker: the partial of evaluate_shard with the job."""
    if dumps == "cloudpickle":
        cloudpickle = pytest.importorskip("cloudpickle")
        dumps, loads = cloudpickle.dumps, cloudpickle.loads
    job = _job(checkpoint="runs/policy", episodes=7, seed=3, replan_every=2, max_steps=9, ensemble_decay=0.01,
               initial_noise="zeros", label="mine", record=1)
    shipped = loads(dumps(functools.partial(evaluate_shard, job)))
    assert shipped.args == (job,) and shipped.func is evaluate_shard
    assert dataclasses.replace(shipped.args[0], shard=(1, 3)).log_path.name == "episodes.shard-1-of-3.jsonl"


def _episodes(path):
    """The records of a log, less what depends on the run (wall time)."""
    return [{k: v for k, v in json.loads(line).items() if k != "wall_time"} for line in path.read_text().splitlines()]


def _tiny_checkpoint(directory, demo_seeds=None):
    """A tiny untrained rgb_only checkpoint speaking ALOHA's cam_high at 28x28 (replanning every 2 of 4 steps)."""
    from geoalign_rl.policy.actor import make_policy, tiny_config
    from geoalign_rl.policy.checkpoint import save_policy

    torch.manual_seed(0)
    cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, variant="rgb_only",
                      gep={"num_views": 1}, processor={"relative_action_dims": ()})
    return save_policy(make_policy(cfg), directory, demo_seeds=demo_seeds)


def test_the_cli_and_the_ablation_write_the_same_log_for_the_same_job(tmp_path):
    from geoalign_rl.ablation import AblationConfig, _evaluate_variant, _evaluation_job
    from geoalign_rl.cli import build_parser, main
    from geoalign_rl.cli.eval import build_job

    policy_dir = _tiny_checkpoint(tmp_path / "policy")
    config = AblationConfig.from_preset("cpu", tasks=(TASK,), episodes=2, eval_seed=1000, max_steps=3,
                                        latency_calls=1)
    log_path = tmp_path / "ablation" / "eval" / "episodes.rgb_only.jsonl"
    argv = ["eval", "--ckpt", str(policy_dir), "--task", TASK, "--episodes", "2", "--seed", "1000",
            "--max-steps", "3", "--out", str(tmp_path / "cli")]
    ablation_job = _evaluation_job(config, policy_dir, [TASK], log_path)
    assert build_job(build_parser().parse_args(argv)) == dataclasses.replace(
        ablation_job, out=tmp_path / "cli", log_name="episodes")  # the same job but for where it is logged

    assert main(argv) == 0
    latencies = _evaluate_variant(config, policy_dir, [TASK], log_path)
    assert len(latencies) == 1
    cli = _episodes(tmp_path / "cli" / "episodes.jsonl")
    assert [r["seed"] for r in cli] == [1000, 1001]
    assert _episodes(log_path) == cli
    assert cli[0]["provenance"]["max_steps"] == 3 and cli[0]["variant"] == "rgb_only"


BATCH_TASK = "aloha/transfer_cube"


def _outcomes(job: EvaluationJob) -> list[tuple]:
    """Runs ``job``; ``(seed, success, steps, return, peak reward)`` of every record in its log, in log order."""
    from geoalign_rl.evaluation_job import run_evaluation
    from geoalign_rl.reporting.episode_log import EpisodeLog

    run_evaluation(job, report=False)
    return [(r["seed"], r["success"], r["steps"], r["episode_return"], r["max_reward"])
            for r in EpisodeLog(job.log_path).records()]


def _batch_job(tmp_path, out: str, **changes) -> EvaluationJob:
    return EvaluationJob(**{"out": tmp_path / out, "tasks": (BATCH_TASK,), "checkpoint": tmp_path / "policy",
                            "episodes": 5, "seed": 3, "max_steps": 9, **changes})


def test_several_envs_and_skipped_frames_give_the_records_of_one_env(tmp_path):
    """5 episodes on 2 sub-envs (not a multiple), rendering every 2nd step only: the records of one env,
    exactly (float returns included), in the log once each."""
    from geoalign_rl.cli import build_parser
    from geoalign_rl.cli.eval import build_job

    _tiny_checkpoint(tmp_path / "policy")
    one = sorted(_outcomes(_batch_job(tmp_path, "one")))
    assert [o[0] for o in one] == [3, 4, 5, 6, 7] and all(o[2] == 9 for o in one)
    assert len({o[3] for o in one}) == 5  # the seeds gave different episodes
    batched = _outcomes(_batch_job(tmp_path, "two", num_envs=2, skip_unread_frames=True))
    assert sorted(batched) == one

    argv = ["eval", "--ckpt", "p", "--task", BATCH_TASK, "--out", "o", "--num-envs", "2", "--skip-unread-frames"]
    job = build_job(build_parser().parse_args(argv))
    assert job.num_envs == 2 and job.skip_unread_frames
    default = build_job(build_parser().parse_args(argv[:-3]))
    assert default.num_envs == 1 and not default.skip_unread_frames


@pytest.mark.slow
def test_a_batched_evaluation_resumes_and_shards_like_one_env(tmp_path):
    """A batched run resumes a log without running or counting an episode twice, and batched shards merge
    into the records of one env."""
    from geoalign_rl.reporting.episode_log import merge_logs

    _tiny_checkpoint(tmp_path / "policy")
    one = sorted(_outcomes(_batch_job(tmp_path, "one")))
    first = _outcomes(_batch_job(tmp_path, "resumed", episodes=3, num_envs=2))
    assert sorted(first) == one[:3]
    resumed = _outcomes(_batch_job(tmp_path, "resumed", num_envs=2))
    assert resumed[:3] == first and sorted(resumed) == one  # the first 3 kept, 2 added, none twice

    shards = [_batch_job(tmp_path, "sharded", num_envs=2, shard=(i, 2)) for i in range(2)]
    for job in shards:
        _outcomes(job)
    merged = merge_logs([job.log_path for job in shards])
    assert [(r["seed"], r["success"], r["steps"], r["episode_return"], r["max_reward"]) for r in merged] == one


def test_demo_seeds_evaluated_anyway_are_marked_in_the_log_and_the_table(tmp_path):
    """allow_demo_seeds runs the policy's own demonstration seeds, but their records say so and the
    results table marks the cells holding them (and says it under the table): never a held-out score."""
    from geoalign_rl.evaluation_job import run_evaluation
    from geoalign_rl.reporting.episode_log import EpisodeLog

    _tiny_checkpoint(tmp_path / "policy", demo_seeds={BATCH_TASK: {3, 4}, "aloha/plate_top": {5}})
    job = _batch_job(tmp_path, "allowed", episodes=3, max_steps=3, allow_demo_seeds=True)
    table = run_evaluation(job)
    marks = {r["seed"]: r.get("demo_seed", False) for r in EpisodeLog(job.log_path).records()}
    assert marks == {3: True, 4: True, 5: False}  # plate_top's seed 5 is another task's
    results = (job.out / "results.md").read_text()
    assert "(2 on demo seeds: not held out)" in results and "(2 on demo seeds: not held out)" in table
    assert "2 of the 3 episodes ran on the policy's own demonstration seeds" in results
    clean = _batch_job(tmp_path, "held_out", episodes=2, seed=10, max_steps=3)
    assert "demo seeds" not in run_evaluation(clean)  # unseen seeds: nothing marked
    assert not any("demo_seed" in r for r in EpisodeLog(clean.log_path).records())


@pytest.mark.slow
def test_four_maniskill_envs_give_the_records_of_one_env(tmp_path):
    """The shipped PushCube policy on 8 seeds, 4 envs against 1: the same records, floats included. Before
    ManiSkillConfig.reconfiguration_freq=1 seed 1005 (its env's second episode) ended otherwise: the CPU
    sim kept state across resets, and the envs' episodes ran after different ones."""
    pytest.importorskip("mani_skill")
    from geoalign_rl.pretrained import shipped_policy_dir

    job = dict(tasks=("maniskill/PushCube-v1",), checkpoint=shipped_policy_dir("push_cube_perception_control"),
               episodes=8, seed=1000, ensemble_decay=0.01, initial_noise="zeros")
    one = sorted(_outcomes(EvaluationJob(out=tmp_path / "one", **job)))
    four = sorted(_outcomes(EvaluationJob(out=tmp_path / "four", num_envs=4, **job)))
    assert [o[0] for o in one] == list(range(1000, 1008)) and four == one


def test_the_policys_demonstration_seeds_are_refused_unless_allowed(tmp_path):
    """A checkpoint's demo_seeds (written by training) may not be scored as held out; a finetuned run
    is checked through its base policy's copy; a checkpoint without the record passes."""
    from geoalign_rl.evaluation_job import check_held_out
    from geoalign_rl.policy.actor import make_policy, tiny_config
    from geoalign_rl.policy.checkpoint import save_policy

    actor = make_policy(tiny_config(), variant="rgb_only")
    policy = save_policy(actor, tmp_path / "policy", demo_seeds={TASK: {0, 1, 2, 1040, 1041}, "aloha/other": {7}})
    base = save_policy(actor, tmp_path / "dsrl" / "base_policy", demo_seeds={TASK: {5}})
    with pytest.raises(ConfigError) as info:
        check_held_out(_job(checkpoint=policy, seed=1000, episodes=50))
    message = str(info.value)
    assert len(message.splitlines()) == 1
    assert "seeds 1000-1049 of aloha/plate_top include 2 seeds of the policy's demonstrations (1040-1041" in message
    assert "they used 5 seeds in 0-1041" in message and "--seed 1042" in message
    check_held_out(_job(checkpoint=policy, seed=1000, episodes=40))  # 1000-1039: none seen
    many = save_policy(actor, tmp_path / "many", demo_seeds={TASK: set(range(0, 20, 2))})
    with pytest.raises(ConfigError, match=r"include 5 seeds of the policy's demonstrations \(0, 2, 4, 6, \.\.\.; "):
        check_held_out(_job(checkpoint=many, seed=0, episodes=10))  # a long overlap is cut short
    check_held_out(_job(checkpoint=policy, seed=0, episodes=3, allow_demo_seeds=True))
    check_held_out(_job(checkpoint=policy, tasks=("aloha/transfer_cube",), seed=7, episodes=1))  # other task's seed
    with pytest.raises(ConfigError, match=r"include 1 seed of the base policy's demonstrations and the fine-tuning's "
                                          r"episodes \(5; "):
        check_held_out(_job(finetuned=tmp_path / "dsrl", seed=0, episodes=10))
    check_held_out(_job(finetuned=tmp_path / "dsrl", seed=20, episodes=10))  # a run that recorded no RL episodes
    (tmp_path / "dsrl" / "latent_policy").mkdir()  # its RL episodes' seeds, as DSRLTrainer.save writes them
    (tmp_path / "dsrl" / "latent_policy" / "config.json").write_text(json.dumps({"training_seeds": {TASK: [[20, 29]]}}))
    with pytest.raises(ConfigError, match=r"include 3 seeds .*\(27-29; they used 11 seeds in 5-29\)"):
        check_held_out(_job(finetuned=tmp_path / "dsrl", seed=27, episodes=10))
    check_held_out(_job(checkpoint=save_policy(actor, tmp_path / "plain"), seed=0))  # no record: not checked
    from geoalign_rl.pretrained import SHIPPED_POLICIES

    entry = next(iter(SHIPPED_POLICIES.values()))  # no record in its config.json: the registry's seeds
    with pytest.raises(ConfigError, match=f"of {entry.task} include"):
        check_held_out(_job(checkpoint=entry.path, tasks=(entry.task,), seed=entry.demo_seeds[1], episodes=5))
    check_held_out(_job(checkpoint=entry.path, tasks=(entry.task,), seed=entry.demo_seeds[1] + 1, episodes=5))
    check_held_out(_job(seed=0))  # a random policy


def test_a_maniskill_log_from_before_the_scene_rebuild_is_not_pooled():
    """ManiSkill records carry the env's reconfiguration_freq in their provenance: episodes recorded before
    it existed (ManiSkill's 0: a seed's episode depended on the ones before it) never pool with new ones."""
    from geoalign_rl.evaluation import check_provenance
    from geoalign_rl.evaluation_job import _env_provenance

    assert _env_provenance("aloha/plate_top", {}) == {}
    new = {"checkpoint": "random", "max_steps": None, "seed": 0, **_env_provenance("maniskill/PushCube-v1", {})}
    assert new["reconfiguration_freq"] == 1
    assert _env_provenance("maniskill/PushCube-v1", {"reconfiguration_freq": 0})["reconfiguration_freq"] == 0
    old = {k: v for k, v in new.items() if k != "reconfiguration_freq"}
    records = [{"task": "maniskill/PushCube-v1", "seed": 0, "success": True, "provenance": old}]
    with pytest.raises(ConfigError, match="reconfiguration_freq: None in the log vs 1 now"):
        check_provenance(records, "maniskill/PushCube-v1", new, "log")
