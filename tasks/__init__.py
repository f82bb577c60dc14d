"""Task definitions, their registry and their scripted experts.

This folder is installed as ``geoalign_rl.tasks`` (see the package mapping in pyproject.toml); it
is never a top-level ``tasks`` module.
"""

if __name__ == "tasks":  # imported as a top-level module, e.g. `import tasks` from the repository root
    raise ImportError("'tasks' is not a top-level module: import geoalign_rl.tasks instead")
