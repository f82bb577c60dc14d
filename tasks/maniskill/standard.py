"""The ManiSkill standard suite: seven offline ManiSkill3 tasks on a Panda with a wrist camera.

Each task is served with ``base_camera`` and the wrist ``hand_camera`` (robot ``panda_wristcam``),
a language instruction, and an episode budget of twice ManiSkill's own ``max_episode_steps`` (the
suite issue asks for at least about twice the demonstration length; ManiSkill's budgets bound its
demonstrations). The tasks themselves are ManiSkill's (``mani_skill.envs.tasks``): their
randomizations and success conditions are documented there.

=====================  ======  ==============================================================
Task                   Budget  Instruction
=====================  ======  ==============================================================
PickCube-v1            100     pick up the red cube and move it to the green goal
StackCube-v1           100     stack the red cube on top of the green cube
PushCube-v1            100     push the cube to the red and white target
PullCube-v1            100     pull the cube back to the red and white target
LiftPegUpright-v1      100     lift the peg lying on the table and stand it upright
PegInsertionSide-v1    200     insert the peg into the hole of the box from the side
PlugCharger-v1         400     plug the charger into the receptacle on the wall
=====================  ======  ==============================================================

Experts (``tasks/maniskill/experts.py``, ManiSkill's motion planners) and their success over 50
seeds are in ``tasks/README.md``. Two are below the 80% bar, a documented defect with its cause
there: **PegInsertionSide-v1 (58%) and PlugCharger-v1 (34%)**. The planned insertion runs to its
end without the object inserted (millimetre clearance, no retries), and the conversion from the
planner's ``pd_joint_pos`` to ``pd_ee_delta_pose`` loses more; collecting them with
``--control-mode pd_joint_pos`` avoids the conversion loss.

Example:
    >>> from geoalign_rl.tasks.registry import get_task
    >>> get_task("maniskill/PegInsertionSide-v1").max_episode_steps
    200
"""

from __future__ import annotations

from typing import Any

from geoalign_rl.tasks.registry import TaskSpec, register_task

__all__ = ["STANDARD_SUITE", "make_maniskill_task"]

# env id -> (instruction, ManiSkill's max_episode_steps)
STANDARD_SUITE: dict[str, tuple[str, int]] = {
    "PickCube-v1": ("pick up the red cube and move it to the green goal", 50),
    "StackCube-v1": ("stack the red cube on top of the green cube", 50),
    "PushCube-v1": ("push the cube to the red and white target", 50),
    "PullCube-v1": ("pull the cube back to the red and white target", 50),
    "LiftPegUpright-v1": ("lift the peg lying on the table and stand it upright", 50),
    "PegInsertionSide-v1": ("insert the peg into the hole of the box from the side", 100),
    "PlugCharger-v1": ("plug the charger into the receptacle on the wall", 200),
}
CAMERAS = ("base_camera", "hand_camera")


def make_maniskill_task(spec: TaskSpec, **overrides: Any):
    """Factory of every ``maniskill/`` task: a :class:`~geoalign_rl.envs.maniskill.ManiSkillEnv`.

    ``overrides`` are :class:`~geoalign_rl.envs.maniskill.ManiSkillConfig` fields plus ``preset``
    (``"cpu"`` or ``"paper"``), ``instruction``, ``extra_cameras`` and ``device``.
    """
    from geoalign_rl.envs.maniskill import ManiSkillConfig, ManiSkillEnv

    preset = overrides.pop("preset", "cpu")
    passthrough = {k: overrides.pop(k) for k in ("instruction", "extra_cameras", "device") if k in overrides}
    fields = {
        "cameras": spec.cameras,
        "control_mode": spec.control_mode,
        "max_episode_steps": spec.max_episode_steps,
        **spec.env_kwargs,
        **overrides,
    }
    config = ManiSkillConfig.from_preset(preset, **fields)
    passthrough.setdefault("instruction", spec.instruction)
    return ManiSkillEnv(spec.name, config=config, **passthrough)


for _env_id, (_instruction, _ms_budget) in STANDARD_SUITE.items():
    register_task(
        TaskSpec(
            id=f"maniskill/{_env_id}",
            suite="maniskill",
            instruction=_instruction,
            cameras=CAMERAS,
            max_episode_steps=2 * _ms_budget,
            control_mode="pd_ee_delta_pose",
            factory=make_maniskill_task,
            description=f"ManiSkill3 {_env_id} on panda_wristcam",
        )
    )
