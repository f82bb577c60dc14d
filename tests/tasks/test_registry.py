"""The task registry: ids, look-ups with close matches, suites, registration rules."""

from __future__ import annotations

import pytest

from geoalign_rl.tasks.maniskill.standard import STANDARD_SUITE
from geoalign_rl.tasks.registry import TaskSpec, get_task, list_tasks, register_task


def test_standard_maniskill_suite_is_registered_with_wrist_cameras():
    ids = {t.id for t in list_tasks("maniskill")}
    assert ids >= {f"maniskill/{e}" for e in STANDARD_SUITE}
    for env_id, (_, ms_budget) in STANDARD_SUITE.items():
        spec = get_task(f"maniskill/{env_id}")
        assert spec.cameras == ("base_camera", "hand_camera")
        assert spec.max_episode_steps == 2 * ms_budget
        assert spec.instruction and spec.name == env_id


def test_aloha_tasks_have_the_three_paper_views():
    tasks = list_tasks("aloha")
    assert "aloha/transfer_cube" in {t.id for t in tasks}
    for t in tasks:
        assert t.cameras == ("cam_high", "cam_left_wrist", "cam_right_wrist")
        assert t.instruction and t.max_episode_steps > 0 and t.control_mode == "joint_pos"


def test_unknown_ids_list_close_matches():
    with pytest.raises(KeyError, match="close matches: \\['aloha/transfer_cube'"):
        get_task("aloha/transfer_cub")
    with pytest.raises(KeyError, match="no suite"):
        list_tasks("libero-ish")


def test_registration_rules():
    def factory(spec, **overrides):
        return (spec, overrides)

    spec = TaskSpec("toy/a", "toy", "do it", ("c",), 5, "joint", factory)
    register_task(spec)
    assert get_task("toy/a").make(x=1) == (spec, {"x": 1})
    register_task(spec)  # the same spec again is fine
    with pytest.raises(ValueError, match="already registered"):
        register_task(TaskSpec("toy/a", "toy", "other", ("c",), 5, "joint", factory))
    with pytest.raises(ValueError, match="expected 'toy/<name>'"):
        TaskSpec("a", "toy", "x", ("c",), 5, "joint", factory)
    with pytest.raises(ValueError, match="max_episode_steps"):
        TaskSpec("toy/b", "toy", "x", ("c",), 0, "joint", factory)


def test_cli_tasks_list_prints_every_task(capsys):
    from geoalign_rl.cli import main

    assert main(["tasks", "list", "--suite", "aloha"]) == 0
    out = capsys.readouterr().out
    for spec in list_tasks("aloha"):
        assert spec.id in out and spec.instruction in out
    assert "maniskill/" not in out
    assert main(["tasks", "list"]) == 0
    out = capsys.readouterr().out
    assert "maniskill/PlugCharger-v1  budget=400" in out and "cameras=base_camera,hand_camera" in out


def test_make_env_lives_above_the_envs_and_the_old_import_names_the_new_one():
    import geoalign_rl
    import geoalign_rl.tasks
    from geoalign_rl.tasks.make import make_batched_env, make_env

    assert geoalign_rl.tasks.make_env is make_env and geoalign_rl.make_env is make_env
    assert geoalign_rl.tasks.make_batched_env is make_batched_env and geoalign_rl.make_batched_env is make_batched_env
    with pytest.raises(ImportError, match="from geoalign_rl.tasks import make_env"):
        from geoalign_rl.envs import make_env as _  # noqa: F401


def test_libero_budgets_are_owned_by_the_env_config():
    from geoalign_rl.config import ConfigError
    from geoalign_rl.envs.libero import SUITE_MAX_STEPS, LiberoConfig
    from geoalign_rl.tasks import libero

    assert libero.SUITE_MAX_STEPS is SUITE_MAX_STEPS
    assert {s: LiberoConfig().episode_steps(s) for s in SUITE_MAX_STEPS} == SUITE_MAX_STEPS
    assert LiberoConfig(max_episode_steps=7).episode_steps("libero_custom") == 7
    with pytest.raises(ConfigError, match="libero_custom.*no standard budget"):
        LiberoConfig().episode_steps("libero_custom")
