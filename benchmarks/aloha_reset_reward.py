"""The floor of the ablation's progress table: each ALOHA geometry task's normalized dense reward at reset.

Mean over the ablation's evaluation seeds 1000-1019, in percent (the progress table's unit): what a
policy that never moves would score as its peak. Run: ``.venv/bin/python benchmarks/aloha_reset_reward.py``.
"""
import geoalign_rl  # noqa: F401  (MUJOCO_GL before torchrl)
import statistics, torch
torch.set_num_threads(1)
from tensordict import TensorDict
from geoalign_rl import keys
from geoalign_rl.tasks import make_env
from geoalign_rl.tasks.registry import suite_tasks
out = {}
for task in suite_tasks("aloha_geometry"):
    env = make_env(task, cameras=("cam_high",), image_size=32)
    base = env
    while not hasattr(base, "task"):  # unwrap the TransformedEnv to the ALOHA env and its task file
        base = base.base_env
    vals = []
    for seed in range(1000, 1020):
        env.reset(TensorDict({keys.SEED: torch.tensor([seed])}, []))
        info = base.task.evaluate(base.physics)
        vals.append(100 * base.task.compute_normalized_dense_reward(base.physics, info))
    env.close()
    out[task] = statistics.mean(vals)
    print(task, round(out[task], 2), flush=True)
print("average", round(statistics.mean(out.values()), 2))
