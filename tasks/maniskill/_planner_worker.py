"""Runs ManiSkill's motion-planning solutions for given seeds (a subprocess with numpy 1.x).

Not imported by the package: :mod:`geoalign_rl.tasks.maniskill.experts` runs this file as a script
with ``PYTHONPATH=<numpy 1.26 overlay>``, because mplib 0.1.1 segfaults under numpy 2. It records
successful plans to ``<out>/<name>.h5``/``.json`` (ManiSkill's trajectory format, ``pd_joint_pos``)
and prints one JSON line per seed on stdout: ``{"seed", "success", "length", "reason"}``.

Usage: ``python _planner_worker.py ENV_ID OUT_DIR NAME SEED [SEED ...]``
"""

import json
import sys


def main(argv):
    env_id, out_dir, name, *seeds = argv
    import gymnasium as gym
    import numpy as np

    from mani_skill.examples.motionplanning.panda.run import MP_SOLUTIONS
    from mani_skill.utils.wrappers.record import RecordEpisode

    if np.__version__.startswith("2"):
        print(json.dumps({"fatal": f"numpy {np.__version__} is loaded: mplib needs numpy 1.x"}), flush=True)
        return 3
    if env_id not in MP_SOLUTIONS:
        print(json.dumps({"fatal": f"no motion-planning solution for {env_id}: ManiSkill has {sorted(MP_SOLUTIONS)}"}), flush=True)
        return 2
    # reconfiguration_freq=1, as ManiSkillEnv: each plan is a function of its seed alone, as its replay is
    env = gym.make(env_id, obs_mode="none", control_mode="pd_joint_pos", render_mode="rgb_array",
                   sim_backend="cpu", render_backend="sapien_cpu", reconfiguration_freq=1)
    env = RecordEpisode(env, output_dir=out_dir, trajectory_name=name, save_video=False,
                        source_type="motionplanning", source_desc="ManiSkill motion planning solution",
                        record_reward=False, save_on_reset=False)
    solve = MP_SOLUTIONS[env_id]
    for seed in map(int, seeds):
        reason, length, success = "", 0, False
        try:
            res = solve(env, seed=seed, debug=False, vis=False)
        except Exception as err:  # the solutions raise on unreachable poses
            res, reason = -1, f"planner error: {err}"
        if res == -1:
            reason = reason or "no motion plan found"
        else:
            success = bool(res[-1]["success"].item())
            length = int(res[-1]["elapsed_steps"].item())
            reason = "" if success else "plan executed but the task was not solved"
        env.flush_trajectory(save=success)
        print(json.dumps({"seed": seed, "success": success, "length": length, "reason": reason}), flush=True)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
