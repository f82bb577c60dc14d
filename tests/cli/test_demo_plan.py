"""`geoalign demo`: which stages run by default and with --from-scratch (the plan, nothing heavy runs)."""

from __future__ import annotations

import pytest

from geoalign_rl.cli import build_parser, main
from geoalign_rl.cli.demo import CONTROL_TASK, EVAL_SEED, plan
from geoalign_rl.pretrained import SHIPPED_POLICIES


def stages(*argv):
    return {s.name: s for s in plan(build_parser().parse_args(["demo", *argv]))}


def test_the_default_loads_the_shipped_policy_and_evaluates_it_on_held_out_seeds():
    entry = SHIPPED_POLICIES["transfer_cube_pixels"]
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


def test_from_scratch_runs_the_commands_that_made_the_shipped_policy(tmp_path):
    entry = SHIPPED_POLICIES["transfer_cube_pixels"]
    plan_ = stages("--from-scratch", "--out", str(tmp_path), "--skip-control", "--skip-doctor")
    assert list(plan_)[:2] == ["demonstrations", "policy training"]
    assert plan_["demonstrations"].argv == (*entry.collect_argv, "--out", str(tmp_path / "demos"))
    assert plan_["policy training"].argv == (*entry.train_argv, "--demos", str(tmp_path / "demos"),
                                             "--out", str(tmp_path / "policy_run"))
    ev = plan_["evaluation"].argv
    assert ev[ev.index("--ckpt") + 1] == str(tmp_path / "policy_run" / "policy")
    shorter = stages("--from-scratch", "--steps", "50", "--num", "20", "--seed", "7")
    train, collect = shorter["policy training"].argv, shorter["demonstrations"].argv
    assert train[train.index("--steps") + 1] == "50"
    assert collect[collect.index("--num") + 1] == "20" and collect[collect.index("--seed") + 1] == "7"


def test_training_options_without_from_scratch_are_refused(tmp_path):
    with pytest.raises(SystemExit, match="add --from-scratch"):
        main(["demo", "--steps", "10", "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())  # refused before anything ran
