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
    ['push_cube_perception_control', 'transfer_cube_keypoints', 'transfer_cube_perception_control', 'transfer_cube_pixels']
    >>> entry = SHIPPED_POLICIES["transfer_cube_pixels"]
    >>> entry.task, entry.variant
    ('aloha/transfer_cube', 'rgb_only')
    >>> shipped_policy_dir("transfer_cube_pixels").name  # both sha256 digests checked
    'transfer_cube_pixels'
    >>> shipped_policy_dir(DEFAULT_POLICY).name  # the main job's
    'transfer_cube_perception_control'
    >>> entry.final_policy_dir(demos="DEMOS", run="RUN", work="WORK").as_posix()  # no refinement stage
    'RUN/policy'
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from geoalign_rl.run_dir import file_sha256

__all__ = ["ShippedPolicy", "SHIPPED_POLICIES", "DEFAULT_POLICY", "WEIGHTS_DIR", "PLACEHOLDERS",
           "ShippedWeightsError", "shipped_policy_dir"]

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
# the weights; evaluated with ACT temporal ensembling (k = 0.01) from zero initial noise. The main
# job's policy until 2026-12-24, kept selectable (`geoalign demo --policy transfer_cube_pixels`).
# The evaluation settings of both entries: ACT temporal ensembling (k = 0.01), the flow from zeros.
_ENSEMBLED = ("--ensemble-decay", "0.01", "--initial-noise", "zeros")
# The keypoint-readout trainings' shared flags (benchmarks/LADDER.md, "A keypoint readout").
_KEYPOINT_RUN = ("--variant", "rgb_only", "--absolute-actions", "--ema-decay", "0.999", "--val-episodes", "10",
                 "--val-every", "500", "--initial-noise", "zeros", "--object-pose-readout", "--pose-readout",
                 "keypoints", "--pose-teacher", "0.5", "--pose-teacher-noise", "0.2")

# The oracle demonstrations both readout entries start from (the cube's pose a training target only).
_COLLECT_ORACLE = ("demos", "collect", "--task", "aloha/transfer_cube", "--num", "100", "--seed", "0",
                   "--cameras", "cam_high", "cam_right_wrist", "--image-size", "112", "--oracle")
# The perception-then-control trainings' shared flags: the keypoint readout, a head without image tokens
# taught on the true poses.
_BLIND_RUN = ("--variant", "rgb_only", "--absolute-actions", "--ema-decay", "0.999", "--val-episodes", "10",
              "--val-every", "1000", "--initial-noise", "zeros", "--object-pose-readout", "--pose-readout",
              "keypoints", "--no-head-images", "--pose-teacher", "1")


def _rollouts(policy: str, seed: int, episodes: int, max_steps: int, out: str) -> tuple[str, ...]:
    """``geoalign demos rollouts`` of ``policy`` on transfer_cube, executed as evaluated (``_ENSEMBLED``)."""
    return ("--threads", "1", "demos", "rollouts", policy, "--task", "aloha/transfer_cube", "--seed", str(seed),
            "--episodes", str(episodes), "--max-steps", str(max_steps), *_ENSEMBLED, "--out", out)


def _refit(flags: tuple[str, ...], out: str, steps: int, lr_scale: str, pose_demos: tuple[str, ...],
           shares: tuple[str, ...], init_from: str) -> tuple[str, ...]:
    """A ``geoalign train`` at lr 1e-4 from ``init_from`` on ``{demos}`` with readout-only ``pose_demos``."""
    return ("--threads", "1", "train", "--demos", "{demos}", "--out", out, "--steps", str(steps), "--lr", "1e-4",
            *flags, "--pose-readout-lr-scale", lr_scale, "--pose-demos", *pose_demos, "--pose-share", *shares,
            "--init-from", init_from)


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
            eval_argv=_ENSEMBLED,
            demo_seeds=(0, 136),
            result="6/50 = 12.0% [5.6, 23.8] on held-out seeds 1000-1049 (2-core AMD EPYC, 2026-12-17; "
                   "12,000 steps took 104 min on a shared machine); the 20 seeds of the demo: 3/20",
        ),
        # The keypoint-readout policy of the learning ladder's rung 2 (benchmarks/LADDER.md, "A keypoint
        # readout"): the same two cameras at 112x112 and the 14-D joint state at run time (no privileged
        # input); trained with the cube's true pose as an auxiliary target (100 demonstrations collected
        # with --oracle, seeds 0-136), teacher forcing, the token readout's rollouts and 2,000 start
        # frames, then a spatial-softmax keypoint readout on the other weights, a DAgger round on its own
        # rollouts. Seeds of the refinement stages: rollouts 3000-3299, start frames 10000-11999. The main
        # job's policy on 2026-12-24 (session 18), kept selectable (`geoalign demo --policy transfer_cube_keypoints`).
        ShippedPolicy(
            name="transfer_cube_keypoints",
            task="aloha/transfer_cube",
            variant="rgb_only",
            sha256={
                "config.json": "3e348286d652f5d46fa87586e26fafce44a12b40462c674e177bd72af9d9df26",
                "model.safetensors": "b155bba4d76e693c0febc7972adf5a5c8487335f79c38f7436b3b78636b96afd",
            },
            collect_argv=_COLLECT_ORACLE,
            train_argv=("--threads", "1", "train", "--variant", "rgb_only", "--steps", "12000", "--absolute-actions",
                        "--ema-decay", "0.999", "--val-episodes", "10", "--val-every", "1000",
                        "--initial-noise", "zeros", "--object-pose-readout", "--pose-teacher", "0.5",
                        "--pose-teacher-noise", "0.2"),
            refine_argv=(
                ("rollouts of the token-readout policy", _rollouts("{run}/policy", 3000, 150, 96, "{work}/rollouts_teach")),
                ("start frames", _rollouts("{run}/policy", 10000, 2000, 1, "{work}/starts")),
                ("keypoint readout", _refit(_KEYPOINT_RUN, "{work}/kp_3k", 3000, "10",
                                            ("{work}/rollouts_teach", "{work}/starts"), ("0.25", "0.25"), "{run}/policy")),
                ("rollouts of the keypoint policy", _rollouts("{work}/kp_3k/policy", 3150, 150, 96, "{work}/rollouts_kp")),
                ("keypoint readout DAgger", _refit(
                    _KEYPOINT_RUN, "{work}/kp_dagger", 2500, "5", ("{work}/rollouts_teach", "{work}/rollouts_kp",
                    "{work}/starts"), ("0.125", "0.125", "0.25"), "{work}/kp_3k/policy")),
            ),
            final_policy="{work}/kp_dagger/policy",
            eval_argv=_ENSEMBLED,
            demo_seeds=(0, 136),
            result="18/50 = 36.0% [24.1, 49.9] on held-out seeds 1000-1049 (2-core AMD EPYC, 2026-12-24; the last "
                   "two trainings took 29 and 20 min); the 20 seeds of the demo: 11/20. Chosen for shipping by this "
                   "result, so those seeds saw that choice",
        ),
        # Perception, then control (benchmarks/LADDER.md, "Perception, then control"): the keypoint readout
        # predicts the cube's pose from the two cameras, and an action head that reads no image token acts on
        # the joint state and that pose (--no-head-images), trained on the true poses (--pose-teacher 1) as
        # the rung-1 oracle controller was. From scratch on the oracle demonstrations (seeds 0-136), then two
        # DAgger rounds for the readout on its own rollouts (seeds 3000-3299) and 2,000 start frames
        # (seeds 10000-11999).
        ShippedPolicy(
            name="transfer_cube_perception_control",
            task="aloha/transfer_cube",
            variant="rgb_only",
            sha256={
                "config.json": "c94b4351a2be78b58698301f4039a1868ff88a1e7c847fbd7da67721358196ce",
                "model.safetensors": "1a7ab89d498c50ab711e6b034efedb4c76855986bf5b27103172f2b58940bc0d",
            },
            collect_argv=_COLLECT_ORACLE,
            train_argv=("--threads", "1", "train", "--steps", "6000", *_BLIND_RUN, "--pose-readout-lr-scale", "3"),
            refine_argv=(
                ("start frames", _rollouts("{run}/policy", 10000, 2000, 1, "{work}/starts")),
                ("rollouts of the first policy", _rollouts("{run}/policy", 3000, 150, 96, "{work}/rollouts_1")),
                ("readout DAgger 1", _refit(_BLIND_RUN, "{work}/dagger_1", 4000, "5", ("{work}/rollouts_1", "{work}/starts"),
                                            ("0.25", "0.25"), "{run}/policy")),
                ("rollouts of the DAgger policy", _rollouts("{work}/dagger_1/policy", 3150, 150, 96, "{work}/rollouts_2")),
                ("readout DAgger 2", _refit(
                    _BLIND_RUN, "{work}/dagger_2", 2500, "5", ("{work}/rollouts_1", "{work}/rollouts_2", "{work}/starts"),
                    ("0.125", "0.125", "0.25"), "{work}/dagger_1/policy")),
            ),
            final_policy="{work}/dagger_2/policy",
            eval_argv=_ENSEMBLED,
            demo_seeds=(0, 136),
            result="42/50 = 84.0% [71.5, 91.7] on held-out seeds 1000-1049, 38/50 = 76.0% [62.6, 85.7] on fresh "
                   "seeds 5000-5049 (2-core AMD EPYC, 2026-12-24; 30 min of training, 21 min of rollouts); the 20 "
                   "seeds of the demo: 18/20. Chosen on validation seeds 2000-2049 (44/50) before any of them",
        ),
        # The same recipe on ManiSkill (benchmarks/LADDER.md, rung 2, "ManiSkill PushCube-v1"): 150 motion-planner
        # demonstrations with the oracle observation (the cube's and the target's positions: training targets
        # only), base_camera at 128x128 (the ManiSkill cpu preset's size), one training from scratch; no DAgger.
        ShippedPolicy(
            name="push_cube_perception_control",
            task="maniskill/PushCube-v1",
            variant="rgb_only",
            sha256={
                "config.json": "b303888a3edf473a91d6a7715c78f0c92b8ec6e08d7019d7d959d9ed02181fdf",
                "model.safetensors": "a21080525f13371058085fd46c2e2b4dd3f51fe711788942849f9c8e88ce6ef6",
            },
            collect_argv=("demos", "collect", "--task", "maniskill/PushCube-v1", "--num", "150", "--seed", "0",
                          "--cameras", "base_camera", "--image-size", "128", "--oracle", "--no-depth"),
            train_argv=("--threads", "1", "train", "--steps", "6000", *_BLIND_RUN, "--pose-readout-lr-scale", "3"),
            eval_argv=_ENSEMBLED,
            demo_seeds=(0, 152),
            result="45/50 = 90.0% [78.6, 95.7] on held-out seeds 1000-1049, 41/50 = 82.0% [69.2, 90.2] on fresh "
                   "seeds 5000-5049 (2-core AMD EPYC, 2026-12-24; 10 min of training, 18.5 min of demonstrations). "
                   "Its execution (ACT ensembling) was kept on validation seeds 2000-2049, 44/50 against 43/50 with "
                   "8-step chunks, measured after the test seeds had been evaluated with ensembling",
        ),
    )
}

DEFAULT_POLICY = "transfer_cube_perception_control"  # the one `geoalign demo` loads (its --policy default)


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
