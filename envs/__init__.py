"""Simulator adapters (ManiSkill, MuJoCo/ALOHA, LIBERO) as TorchRL environments.

This folder is installed as ``geoalign_rl.envs`` (see the package mapping in pyproject.toml); it
is never a top-level ``envs`` module.
"""

if __name__ == "envs":  # imported as a top-level module, e.g. `import envs` from the repository root
    raise ImportError("'envs' is not a top-level module: import geoalign_rl.envs instead")
