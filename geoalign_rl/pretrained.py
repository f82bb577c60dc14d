"""Weights this project trained with its own commands and ships inside the package.

No weights can be downloaded on the machines this project is built on, so a policy that the main job
(``geoalign demo``) can show working in minutes has to travel with the code. Every shipped entry is
a policy checkpoint directory (``config.json`` + ``model.safetensors``, the layout ``geoalign train``
writes) under ``geoalign_rl/weights/<name>/``, described here with the sha256 of both files, the
commands that made it (the demo's ``--from-scratch`` runs exactly them: demonstrations, a training, then
any refinement stages) and what it scored. Loading checks both digests first: a changed or truncated
file is refused, never used.

Example:
    >>> sorted(SHIPPED_POLICIES)
    ['transfer_cube_pixels']
    >>> entry = SHIPPED_POLICIES["transfer_cube_pixels"]
    >>> entry.task, entry.variant
    ('aloha/transfer_cube', 'rgb_only')
    >>> shipped_policy_dir("transfer_cube_pixels").name  # both sha256 digests checked
    'transfer_cube_pixels'
    >>> entry.final_policy_dir(demos="DEMOS", run="RUN", work="WORK").as_posix()  # no refinement stage
    'RUN/policy'
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from geoalign_rl.run_dir import file_sha256

__all__ = ["ShippedPolicy", "SHIPPED_POLICIES", "WEIGHTS_DIR", "PLACEHOLDERS", "ShippedWeightsError",
           "shipped_policy_dir"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
# The folders a refinement stage's argv and an entry's final_policy name as {demos}, {run}, {work}:
# the demonstrations, the first training's run folder, a folder for the refinement stages.
PLACEHOLDERS = ("demos", "run", "work")
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")


class ShippedWeightsError(RuntimeError):
    """A shipped weight file is missing or its sha256 is not the recorded one."""


@dataclass(frozen=True)
class ShippedPolicy:
    """One shipped policy checkpoint: what it is, how it was made, what it scored."""

    name: str  # folder under geoalign_rl/weights/
    task: str  # the task it was trained and evaluated on
    variant: str  # the GeoAlign variant (policy/config.py VARIANTS)
    sha256: dict[str, str]  # file name -> sha256 of its bytes
    # The geoalign subcommands (argv after `geoalign`) that made it, without their --out / --demos
    # paths: demonstrations, then training. `geoalign demo --from-scratch` runs them.
    collect_argv: tuple[str, ...]
    train_argv: tuple[str, ...]
    eval_argv: tuple[str, ...]  # the evaluation settings its result was measured with
    demo_seeds: tuple[int, int]  # first and last seed its demonstration collection tried (evaluate beyond)
    result: str  # the measured success, with its seeds and machine
    # Stages run after the training, in order: (stage name, geoalign argv) where {demos}, {run} and
    # {work} (PLACEHOLDERS) stand for the folders; e.g. a second training started from {run}/policy.
    refine_argv: tuple[tuple[str, tuple[str, ...]], ...] = ()
    final_policy: str = "{run}/policy"  # the checkpoint directory that was shipped, with the same placeholders

    def __post_init__(self):
        names: list[str] = []
        for stage in self.refine_argv:
            if not (isinstance(stage, tuple) and len(stage) == 2 and isinstance(stage[0], str) and stage[0]
                    and isinstance(stage[1], tuple) and all(isinstance(arg, str) for arg in stage[1])):
                raise ValueError(f"shipped policy {self.name!r}: refine stage {stage!r} is invalid: expected "
                                 "(name, argv) with a non-empty name and a tuple of strings")
            name, argv = stage
            if name in names:
                raise ValueError(f"shipped policy {self.name!r}: refine stage name {name!r} is used twice: "
                                 "expected one name per stage")
            names.append(name)
            for arg in argv:
                _check_placeholders(arg, f"shipped policy {self.name!r}: refine stage {name!r} argument")
        _check_placeholders(self.final_policy, f"shipped policy {self.name!r}: final_policy")

    @property
    def path(self) -> Path:
        return WEIGHTS_DIR / self.name

    def refine(self, *, demos, run, work) -> tuple[tuple[str, tuple[str, ...]], ...]:
        """``refine_argv`` with its placeholders replaced by these folders (paths, or words to print)."""
        folders = {"demos": demos, "run": run, "work": work}
        return tuple((name, tuple(_fill(arg, folders) for arg in argv)) for name, argv in self.refine_argv)

    def final_policy_dir(self, *, demos, run, work) -> Path:
        """``final_policy`` with its placeholders replaced by these folders."""
        return Path(_fill(self.final_policy, {"demos": demos, "run": run, "work": work}))


def _fill(text: str, folders: dict) -> str:
    """``text`` with each placeholder replaced by its folder."""
    return _PLACEHOLDER.sub(lambda m: str(folders[m.group(1)]), text)


def _check_placeholders(text: str, what: str) -> None:
    """Raises ValueError where ``text`` has a brace that is not one of PLACEHOLDERS."""
    unknown = [m.group(0) for m in _PLACEHOLDER.finditer(text) if m.group(1) not in PLACEHOLDERS]
    rest = _PLACEHOLDER.sub("", text)
    if unknown or "{" in rest or "}" in rest:
        raise ValueError(f"{what} {text!r} has {unknown[0] if unknown else 'a stray brace'}: expected only the "
                         f"placeholders {', '.join('{' + name + '}' for name in PLACEHOLDERS)}")


# The pixel policy of the learning ladder's rung 2 (benchmarks/LADDER.md, "Rung 2"): an image
# policy (no privileged state) on two cameras at 112x112, 100 scripted demonstrations (seeds 0-136,
# of which 100 succeeded), 12,000 steps of the cpu preset with absolute joint targets and an EMA of
# the weights; evaluated with ACT temporal ensembling (k = 0.01) from zero initial noise. Below the
# main job's 50% goal: the best pixel policy trained so far, to be replaced by a better one.
SHIPPED_POLICIES: dict[str, ShippedPolicy] = {
    p.name: p
    for p in (
        ShippedPolicy(
            name="transfer_cube_pixels",
            task="aloha/transfer_cube",
            variant="rgb_only",
            sha256={
                "config.json": "7f5b7afee619e3bf6ffc5c6350053c05b91d8ea15cd0d09a3224f015e451428c",
                "model.safetensors": "d3ebde7dd53c26d159f905e92c3a676870e6e4cbfdc56eba9af332d8ff5c6fe5",
            },
            collect_argv=("demos", "collect", "--task", "aloha/transfer_cube", "--num", "100", "--seed", "0",
                          "--cameras", "cam_high", "cam_right_wrist", "--image-size", "112"),
            train_argv=("--threads", "1", "train", "--variant", "rgb_only", "--steps", "12000", "--absolute-actions",
                        "--ema-decay", "0.999", "--val-episodes", "10", "--val-every", "1000",
                        "--initial-noise", "zeros"),
            eval_argv=("--ensemble-decay", "0.01", "--initial-noise", "zeros"),
            demo_seeds=(0, 136),
            result="6/50 = 12.0% [5.6, 23.8] on held-out seeds 1000-1049 (2-core AMD EPYC, 2026-12-17; "
                   "12,000 steps took 104 min on a shared machine); the 20 seeds of the demo: 3/20",
        ),
    )
}


def shipped_policy_dir(name: str) -> Path:
    """The checkpoint directory of shipped policy ``name``, after checking both files' sha256.

    Raises:
        KeyError: no shipped policy has that name.
        ShippedWeightsError: a file is missing or differs from the recorded digest.
    """
    if name not in SHIPPED_POLICIES:
        raise KeyError(f"shipped policy {name!r} is unknown: expected one of {sorted(SHIPPED_POLICIES)}")
    entry = SHIPPED_POLICIES[name]
    for file, digest in entry.sha256.items():
        path = entry.path / file
        if not path.is_file():
            raise ShippedWeightsError(f"shipped weight file {path} is missing: reinstall the package, or run "
                                      f"`geoalign demo --from-scratch` to train the policy here")
        actual = file_sha256(path)
        if actual != digest:
            raise ShippedWeightsError(f"shipped weight file {path} has sha256 {actual}: expected {digest} "
                                      f"(the file was changed; restore it with git, or train with --from-scratch)")
    return entry.path
