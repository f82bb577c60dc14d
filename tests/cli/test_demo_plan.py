"""`geoalign demo`: which stages run by default and with --from-scratch (the plan, nothing heavy runs)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from geoalign_rl.cli import build_parser, main
from geoalign_rl.cli.demo import CONTROL_TASK, EVAL_SEED, _made_by, plan, policy_dir
from geoalign_rl.pretrained import DEFAULT_POLICY, SHIPPED_POLICIES

REFINED = "refined_for_test"  # a shipped entry with refinement stages, registered by the `refined` fixture


def stages(*argv):
    return {s.name: s for s in plan(build_parser().parse_args(["demo", *argv]))}


def test_the_default_loads_the_shipped_policy_and_evaluates_it_on_held_out_seeds():
    entry = SHIPPED_POLICIES[DEFAULT_POLICY]
    plan_ = stages()
    assert "policy: shipped weights" in plan_ and "policy training" not in plan_ and "demonstrations" not in plan_
    ev = plan_["evaluation"].argv
    assert ev[ev.index("--ckpt") + 1] == str(entry.path) and ev[ev.index("--task") + 1] == entry.task
    assert int(ev[ev.index("--seed") + 1]) == EVAL_SEED > entry.demo_seeds[1]  # no demonstration seed is evaluated
    assert ev[ev.index("--record") + 1] == "1"
    assert " ".join(entry.eval_argv) in " ".join(ev)  # evaluated as its result was measured
    assert [s.name for s in plan_.values() if s.trained] == ["GEP post-training", "control: state-only policy"]
    control = plan_["control: evaluation"].argv
    assert control[control.index("--task") + 1] == CONTROL_TASK
    assert control[control.index("--ensemble-decay") + 1] == "0.01"  # rung 1's execution (benchmarks/LADDER.md)


def test_the_default_policys_recipe_parses_and_ends_at_its_final_policy(tmp_path):
    """Every command of the default entry's from-scratch plan is a valid geoalign command line (a typo in
    a refinement stage would otherwise show only hours into --from-scratch), and the evaluation reads
    the last refinement's policy."""
    entry = SHIPPED_POLICIES[DEFAULT_POLICY]
    plan_ = stages("--from-scratch", "--out", str(tmp_path), "--skip-control", "--skip-doctor")
    names = list(plan_)
    assert names[:2] == ["demonstrations", "policy training"] and len(entry.refine_argv) >= 1
    assert names[2:2 + len(entry.refine_argv)] == [name for name, _ in entry.refine_argv]
    for stage in plan_.values():
        build_parser().parse_args(list(stage.argv))  # exits on an unknown flag or a bad value
    ev = plan_["evaluation"].argv
    final = entry.final_policy_dir(demos=tmp_path / "demos", run=tmp_path / "policy_run", work=tmp_path / "refine")
    assert ev[ev.index("--ckpt") + 1] == str(final) and final != tmp_path / "policy_run" / "policy"
    trained = [s.name for s in plan_.values() if s.trained]
    retrained = [name for name, argv in entry.refine_argv if "train" in argv and "rollouts" not in argv]
    assert retrained and trained[:1 + len(retrained)] == ["policy training", *retrained]
    assert "start frames" in plan_ and "start frames" not in trained  # rollouts train nothing


def test_from_scratch_runs_the_commands_that_made_the_shipped_policy(tmp_path):
    entry = SHIPPED_POLICIES["transfer_cube_pixels"]
    plan_ = stages("--from-scratch", "--policy", entry.name, "--out", str(tmp_path), "--skip-control", "--skip-doctor")
    assert list(plan_)[:2] == ["demonstrations", "policy training"]
    assert plan_["demonstrations"].argv == (*entry.collect_argv, "--out", str(tmp_path / "demos"))
    assert plan_["policy training"].argv == (*entry.train_argv, "--demos", str(tmp_path / "demos"),
                                             "--out", str(tmp_path / "policy_run"))
    ev = plan_["evaluation"].argv
    assert ev[ev.index("--ckpt") + 1] == str(tmp_path / "policy_run" / "policy")
    shorter = stages("--from-scratch", "--policy", entry.name, "--steps", "50", "--num", "20", "--seed", "7")
    train, collect = shorter["policy training"].argv, shorter["demonstrations"].argv
    assert train[train.index("--steps") + 1] == "50"
    assert collect[collect.index("--num") + 1] == "20" and collect[collect.index("--seed") + 1] == "7"
    assert _made_by(entry) == [f"geoalign {' '.join(entry.collect_argv)} --out DEMOS",  # what the default prints
                               f"geoalign {' '.join(entry.train_argv)} --demos DEMOS --out RUN"]


@pytest.fixture
def refined(monkeypatch):
    """The shipped entry with two refinement stages and a final policy of its own, as REFINED while a test runs."""
    entry = replace(SHIPPED_POLICIES["transfer_cube_pixels"], name=REFINED, final_policy="{work}/kp/policy",
                    refine_argv=(
                        ("keypoint readout", ("--threads", "1", "train", "--demos", "{demos}", "--init-from",
                                              "{run}/policy", "--steps", "300", "--out", "{work}/kp")),
                        ("readout check", ("policy", "info", "--ckpt", "{work}/kp/policy")),
                    ))
    monkeypatch.setitem(SHIPPED_POLICIES, REFINED, entry)  # before build_parser: --policy's choices
    return entry


def test_from_scratch_runs_the_refinement_stages_after_the_training_and_evaluates_their_policy(refined):
    args = build_parser().parse_args(["demo", "--from-scratch", "--policy", REFINED, "--skip-control"])
    out, plan_ = Path(args.out), plan(args)
    assert [s.name for s in plan_][:5] == ["doctor", "demonstrations", "policy training", "keypoint readout",
                                           "readout check"]
    by_name = {s.name: s for s in plan_}
    assert by_name["policy training"].argv[-2:] == ("--out", str(out / "policy_run"))
    assert by_name["keypoint readout"].argv == (
        "--threads", "1", "train", "--demos", str(out / "demos"), "--init-from", str(out / "policy_run" / "policy"),
        "--steps", "300", "--out", str(out / "refine" / "kp"))
    assert by_name["readout check"].argv == ("policy", "info", "--ckpt", str(out / "refine" / "kp" / "policy"))
    assert [s.name for s in plan_ if s.trained] == ["policy training", "keypoint readout", "GEP post-training"]
    assert policy_dir(args) == out / "refine" / "kp" / "policy"
    ev = by_name["evaluation"].argv
    assert ev[ev.index("--ckpt") + 1] == str(out / "refine" / "kp" / "policy")
    # Without --from-scratch the shipped weights are loaded, and every command that made them is printed.
    assert _made_by(refined)[2:] == [
        "geoalign --threads 1 train --demos DEMOS --init-from RUN/policy --steps 300 --out WORK/kp",
        "geoalign policy info --ckpt WORK/kp/policy"]
    assert "keypoint readout" not in stages("--policy", REFINED)


def test_a_refinement_stage_named_like_a_demo_stage_is_refused(monkeypatch):
    entry = replace(SHIPPED_POLICIES["transfer_cube_pixels"], name=REFINED,
                    refine_argv=(("evaluation", ("policy", "info", "--ckpt", "{run}/policy")),))
    monkeypatch.setitem(SHIPPED_POLICIES, REFINED, entry)
    with pytest.raises(ValueError, match=r"\['evaluation'\] are stage names of the demo"):
        stages("--from-scratch", "--policy", REFINED)


def test_training_options_without_from_scratch_are_refused(tmp_path):
    with pytest.raises(SystemExit, match="add --from-scratch"):
        main(["demo", "--steps", "10", "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())  # refused before anything ran
