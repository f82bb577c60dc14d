"""Behaviour cloning of a GeoAlign policy on a demonstration store (``geoalign train``).

:func:`train_policy` wires the pieces together once:

* the policy config is the ``preset``'s with the store's cameras, image size, state and action
  dimensions (so a store and a policy can never disagree), and the GEP checkpoints given;
* the processor's normalization statistics are fitted on the store's successful episodes;
* batches come from :class:`~geoalign_rl.demos.ActionChunkSampler` (16-step chunks with padding
  masks) drawing from the trainer's generator, so a resumed run sees the same data order;
* images get the paper's color jitter; frozen GEP features can come from a feature cache
  (``geoalign geometry cache``) instead of running the encoder;
* the loss's per-sample randomness (flow noise and time, state dropout) is drawn into each batch
  from the same generator, so the run does not depend on the world size or on ``grad_accum``
  (``torchrun --nproc-per-node N -m geoalign_rl.cli train ...`` reaches one process's weights);
* :class:`~geoalign_rl.training.trainer.Trainer` runs the loop (resumable, atomic checkpoints,
  CSV metrics, loss plot), and the final weights are exported with
  :func:`~geoalign_rl.policy.checkpoint.save_policy` to ``run_dir/policy``, the checkpoint every
  variant is evaluated from (the selection rule: the last step).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDictBase

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.progress import get_logger
from geoalign_rl.run_dir import pin_settings
from geoalign_rl.training.augment import ColorJitter
from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.distributed import DistributedContext, policy_activation_bytes
from geoalign_rl.training.trainer import Trainer, load_train_state

__all__ = ["train_policy", "policy_config_for_store", "split_episodes", "held_out_batch", "open_loop_action_error",
           "export_run_policy", "training_seeds", "split_object_pose", "object_position_error_cm", "position_errors_cm",
           "oracle_pose_layout", "readout_only"]

if TYPE_CHECKING:
    from geoalign_rl.policy.config import GeoAlignConfig

log = get_logger(__name__)


def policy_config_for_store(store, preset: str = "cpu", variant: str = "geoalign", *, object_pose_readout: bool = False,
                            **overrides: Any):
    """The ``preset``'s :class:`~geoalign_rl.policy.config.GeoAlignConfig`, fitted to ``store``'s data.

    ``store`` is a :class:`~geoalign_rl.demos.DemoStore` or its directory. Cameras, image size, state
    and action dimensions and the number of GEP views come from the store; arm joints are predicted
    relative to the state only for ALOHA stores (absolute joint targets: ``ALOHA_RELATIVE_DIMS``), and
    absolute otherwise (ManiSkill's and LIBERO's delta actions). ``overrides`` win over both.

    ``object_pose_readout=True`` (an ALOHA or ManiSkill store collected with cameras and ``--oracle``):
    the policy reads the robot's own state only (ALOHA's 14 joints; ManiSkill's joints and TCP pose)
    and predicts the store's oracle entries (the objects' poses) from its images
    (``GeoAlignConfig.object_pose_dim``), instead of reading them as an oracle policy does.
    """
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.config import GeoAlignConfig
    from geoalign_rl.policy.processor import ALOHA_RELATIVE_DIMS

    if not isinstance(store, DemoStore):
        store = DemoStore(store)

    given = overrides.pop("camera_names", None)
    cameras = tuple(store.cameras if given is None else given)  # () : a state-only policy
    missing = [c for c in cameras if c not in store.cameras]
    if missing:
        raise ConfigError(f"cameras {missing} are not in the demonstrations: they have {store.cameras}")
    schema = store.schema
    # One GEP view per camera; arm joints relative only for ALOHA's absolute joint targets (ManiSkill's and
    # LIBERO's delta end-effector actions are already relative). Explicit overrides win.
    gep = overrides.pop("gep", None)
    if gep is None or isinstance(gep, dict):
        overrides["gep"] = {"num_views": max(1, len(cameras)), **(gep or {})}  # unused without a camera
    else:
        overrides["gep"] = gep
    processor = overrides.pop("processor", None)
    if processor is None or isinstance(processor, dict):
        aloha = all(e.task.startswith("aloha/") for e in store.episodes)
        processor = {"relative_action_dims": ALOHA_RELATIVE_DIMS if aloha else (), **(processor or {})}
    overrides["processor"] = processor
    if cameras:
        image_shape = schema["/".join((*keys.IMAGE, cameras[0]))]["shape"]  # [3, H, W]
        overrides.setdefault("image_size", (int(image_shape[1]), int(image_shape[2])))
    # A store collected with the oracle observation (task objects' poses in the state) makes an oracle policy;
    # one collected with zoomed cameras, a policy evaluated with the same zoom.
    collected = store.manifest.get("collection", {}).get("collect", {})
    oracle, oracle_tcp = bool(collected.get("oracle", False)), bool(collected.get("oracle_tcp", False))
    overrides.setdefault("camera_zoom", _store_camera_zoom(store, cameras))
    state_dim = schema["/".join(keys.STATE)]["shape"][-1]
    if object_pose_readout:
        tasks = {e.task for e in store.episodes}
        if not (oracle and cameras and len(tasks) == 1) or oracle_tcp:
            raise ConfigError(f"object_pose_readout=True is invalid for {store.root}: expected a store of one task "
                              f"collected with cameras and --oracle (the poses it predicts are the oracle entries), "
                              f"got oracle={oracle}, cameras={cameras}, tasks={sorted(tasks)}"
                              + (" and oracle_tcp=True (its TCP entries are no object's pose)" if oracle_tcp else ""))
        pose_dim = _oracle_dim(tasks.pop(), int(state_dim))
        overrides.setdefault("object_pose_dim", pose_dim)
        state_dim, oracle = int(state_dim) - pose_dim, False
    overrides.setdefault("oracle_state", oracle)
    overrides.setdefault("oracle_tcp", oracle_tcp and bool(overrides["oracle_state"]))
    action_dim = schema[keys.ACTION]["shape"][-1]
    return GeoAlignConfig.from_preset(
        preset,
        variant=variant,
        camera_names=cameras,
        state_dim=int(state_dim),
        action_dim=int(action_dim),
        **overrides,
    )


def _oracle_dim(task: str, state_dim: int) -> int:
    """How many of a ``state_dim``-D oracle state of ``task`` are oracle entries (the objects' poses): all but
    ALOHA's 14 joints, or ManiSkill's :func:`~geoalign_rl.envs.maniskill.oracle_layout` of the env."""
    if task.startswith("aloha/"):
        from geoalign_rl.envs.aloha import ALOHA_STATE_LAYOUT

        return state_dim - len(ALOHA_STATE_LAYOUT)
    if task.startswith("maniskill/"):
        from geoalign_rl.envs.maniskill import oracle_layout

        return len(oracle_layout(task.split("/", 1)[1]))
    raise ConfigError(f"task {task!r} has no oracle observation: expected an aloha/ or maniskill/ task")


def train_policy(
    demos: str | os.PathLike,
    run_dir: str | os.PathLike,
    *,
    train_config: TrainConfig,
    policy_config: GeoAlignConfig | None = None,
    feature_cache: str | os.PathLike | None = None,
    show_progress: bool = True,
    distributed: DistributedContext | None = None,
    variant: str | None = None,
    pose_demos: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
    pose_share: float | Sequence[float] = 0.0,
    init_from: str | os.PathLike | None = None,
    **policy_overrides: Any,
) -> Path:
    """Trains (or resumes) a policy on the demonstrations in ``demos``; returns the policy directory.

    Both configs come resolved (presets are resolved by the caller, e.g.
    ``TrainConfig.from_preset(name)`` and ``policy_config_for_store(demos, name, variant)``).

    Args:
        demos: a demonstration store directory (``geoalign demos collect``).
        run_dir: the run directory (checkpoints, metrics, ``policy/``); rerunning resumes it.
        train_config: the run's :class:`TrainConfig` (it owns the learning rates and weight decay).
        policy_config: the policy's :class:`~geoalign_rl.policy.config.GeoAlignConfig`, fitted to the
            store (:func:`policy_config_for_store`; checked against it). ``None``: the shorthand
            ``policy_config_for_store(demos, variant=variant, **policy_overrides)`` (the cpu preset).
        feature_cache: a GEP feature cache of the same store, read instead of running the frozen
            encoder (refused for ``unfrozen_encoder``).
        distributed: this process's place in a ``torchrun`` run
            (:func:`~geoalign_rl.training.distributed.init_distributed`); ``None``: one process.
        variant, policy_overrides: the shorthand's variant (default ``geoalign``) and
            :class:`GeoAlignConfig` field overrides; only without ``policy_config``.
        pose_demos: one or more stores of the policy's own rollouts on the oracle env
            (:func:`geoalign_rl.training.rollouts.record_rollouts`, DAgger's states), for a policy with an
            object-pose readout: a share ``pose_share`` of each batch comes from each (every episode, solved
            or not), with every action step masked out of the flow loss (the executed actions are no expert
            labels), so those frames train the readout only (``loss_pose``).
        pose_share: the share of each batch from each of ``pose_demos`` (one number per store), each in
            (0, 1) and together below 1; only with ``pose_demos``. A store's rows are
            ``round(share * batch_size)``, at least one; the demonstrations keep at least one.
        init_from: a policy directory (``save_policy``) whose weights (and normalization statistics) the run
            starts from instead of fresh ones, e.g. to fine-tune on rollouts; its config must equal the
            run's, except ``pose_readout`` (then the readout starts fresh; every other stage and the pose
            normalization are loaded), ``head_reads_images`` (then only the pose stage is loaded) and the
            pose-teacher settings (see ``_load_initial_weights``).
            A resumed run starts from its checkpoint.
    """
    from geoalign_rl.demos import ActionChunkSampler, DemoStore, DemoStoreError
    from geoalign_rl.demos.validate import check_frames
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.checkpoint import save_policy
    from geoalign_rl.policy.loss import FlowMatchingLoss

    run_dir = Path(run_dir)
    store = DemoStore(demos)
    # The frames training reads are the committed ones (sha256) and finite, or the run stops here, by episode.
    problems = check_frames(store, [e.index for e in store.episodes if e.success])
    if problems:
        more = f"; {len(problems) - 1} more problem(s)" if len(problems) > 1 else ""
        raise DemoStoreError(f"{demos} cannot be trained on: {problems[0]}{more} "
                             f"(`geoalign demos validate {demos}` lists them)")
    if policy_config is None:
        config = policy_config_for_store(store, variant=variant or "geoalign", **policy_overrides)
    elif variant is not None or policy_overrides:
        raise TypeError(f"train_policy got policy_config and also variant/overrides {sorted(policy_overrides)}: "
                        "put them in the config (policy_config_for_store(demos, preset, variant, **overrides))")
    else:
        config = policy_config
        _check_store(config, store)
    pose_stores, pose_shares = _open_pose_demos(pose_demos, pose_share, config, store, feature_cache)
    if sum(_pose_rows(pose_shares, train_config.batch_size)) >= train_config.batch_size:
        raise ConfigError(f"pose_share={pose_share!r} leaves no demonstration in a batch of {train_config.batch_size}: "
                          "expected smaller shares (or a larger batch)")
    if train_config.pose_readout_lr_scale != 1.0 and not (config.object_pose_dim and config.pose_readout == "keypoints"):
        raise ConfigError(f"TrainConfig.pose_readout_lr_scale={train_config.pose_readout_lr_scale!r} is invalid for a "
                          f"policy without a keypoint readout (pose_readout={config.pose_readout!r}, object_pose_dim="
                          f"{config.object_pose_dim}): expected 1.0, or --pose-readout keypoints")
    pose_layout, no_layout = None, ""  # the readout's entries by name: per-object errors, the symmetric-yaw mask
    if config.object_pose_dim and (train_config.val_episodes or train_config.pose_mask_symmetric_yaw
                                   or train_config.pose_keypoint_weight):
        try:
            pose_layout = oracle_pose_layout(store, config)
        except ConfigError as e:
            no_layout = str(e)
    pose_ignore: list[int] = []
    if train_config.pose_mask_symmetric_yaw:
        from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

        what = "TrainConfig.pose_mask_symmetric_yaw=True (--pose-mask-symmetric-yaw) is invalid"
        if pose_layout is None:
            raise ConfigError(f"{what}: {no_layout or 'the policy has no object-pose readout (expected --object-pose-readout)'}")
        if not pose_layout[1]:
            raise ConfigError(f"{what} for {store.episodes[0].task}: it has no body seen modulo a turn (a task's "
                              "yaw_symmetry, e.g. the plate tasks' block): nothing to mask")
        pose_ignore = SymmetricYaw(*pose_layout).unobservable()
    keypoint_objects: list[int] = []
    calibration = [k(c) for c in config.camera_names for k in (keys.intrinsic_key, keys.extrinsic_key)]
    if config.pose_keypoint_rays:  # the readout reads each frame's calibration, at training as at deployment
        for s in [store, *pose_stores]:
            missing = ["/".join(k) for k in calibration if "/".join(k) not in s.schema]
            if missing:
                raise ConfigError(f"pose_keypoint_rays=True (--pose-keypoint-rays) is invalid for {s.root}: it has no "
                                  f"camera calibration {missing} (collect with the env's camera_params, as `demos "
                                  "collect` and `demos rollouts` do)")
    if train_config.pose_keypoint_weight:
        from geoalign_rl.envs.aloha import pose_bodies

        what = f"TrainConfig.pose_keypoint_weight={train_config.pose_keypoint_weight!r} (--pose-keypoint-weight) is invalid"
        if config.pose_readout != "keypoints" or not config.object_pose_dim:
            raise ConfigError(f"{what}: expected a keypoint readout (--object-pose-readout --pose-readout keypoints), "
                              f"got pose_readout={config.pose_readout!r}, object_pose_dim={config.object_pose_dim}")
        if pose_layout is None:
            raise ConfigError(f"{what}: {no_layout}")
        for s in [store, *pose_stores]:
            missing = ["/".join(k) for k in calibration if "/".join(k) not in s.schema]
            if missing:
                raise ConfigError(f"{what} for {s.root}: it has no camera calibration {missing} (collect with the "
                                  "env's camera_params, as `demos collect` and `demos rollouts` do)")
        # the task's objects (not the TCP entries of an --oracle-tcp store: those are the grippers)
        keypoint_objects = [o for b, o in pose_bodies(pose_layout[0]).items() if not b.startswith("tcp_")]
        if not keypoint_objects:
            raise ConfigError(f"{what}: the pose layout of {store.episodes[0].task} names no object with x, y, z")
    ctx = distributed or DistributedContext()
    run_settings = {"policy": config.to_dict(), "train": train_config.result_dict(),
                    "demos": str(Path(demos).resolve()), "feature_cache": str(feature_cache or "")}
    if pose_stores:  # only then, so the runs started before these options resume
        # their episode counts too: a store topped up between resumes would change the data order
        run_settings["pose_demos"] = [{"store": str(Path(s.root).resolve()), "share": share, "episodes": s.num_episodes}
                                      for s, share in zip(pose_stores, pose_shares)]
    if init_from is not None:
        run_settings["init_from"] = str(Path(init_from).resolve())
    if ctx.is_main:  # refuse a resume with other settings now; pin them once the run starts
        _drop_retired_policy_fields(run_dir)
        _pin_run_config(run_dir, run_settings, write=False)
    ctx.barrier()

    cache = None
    if feature_cache is not None:
        from geoalign_rl.geometry.cache import GEPFeatureCache

        cache = GEPFeatureCache(feature_cache)
        cache.check_compatible(config.resolved_gep())
        if len(cache) != store.num_frames:
            raise ConfigError(f"feature cache {feature_cache} has {len(cache)} frames: the store has {store.num_frames}")
    torch.manual_seed(train_config.seed)  # the same initial weights in every process and every rerun
    actor = make_policy(config, use_cached_features=cache is not None)

    obs_keys = config.observation_keys()  # the keypoint supervision reads the calibration too
    obs_keys += [k for k in calibration if keypoint_objects and k not in obs_keys]
    train_episodes, val_episodes = split_episodes(store, train_config.val_episodes)
    sampler = ActionChunkSampler(store, horizon=config.horizon, batch_size=train_config.batch_size, obs_keys=obs_keys,
                                 episodes=train_episodes)
    # Normalization statistics over every frame of the training episodes (states and chunks only).
    stats_sampler = ActionChunkSampler(store, horizon=config.horizon, obs_keys=[keys.STATE], episodes=train_episodes)
    everything = split_object_pose(stats_sampler.sample_at(stats_sampler.rows), config)
    actor.processor.fit(everything[keys.STATE], everything[keys.ACTION_CHUNK], everything[keys.ACTION_IS_PAD])
    if config.object_pose_dim:
        actor.stage(keys.POSE_STAGE).readout.fit(everything[keys.OBJECT_POSE])
    if init_from is not None:
        _load_initial_weights(actor, init_from)
    starts = torch.tensor([e.start for e in store.episodes])
    jitter = ColorJitter(*train_config.color_jitter)
    pose_samplers = [ActionChunkSampler(s, horizon=config.horizon, obs_keys=obs_keys, successful_only=False)
                     for s in pose_stores]

    def sample(generator: torch.Generator, batch_size: int) -> TensorDictBase:
        rows = _pose_rows(pose_shares, batch_size)  # from each rollout store
        batch = split_object_pose(sampler.sample(batch_size - sum(rows), generator=generator), config)
        extra = [readout_only(split_object_pose(s.sample(n, generator=generator), config))
                 for s, n in zip(pose_samplers, rows)]
        if extra:
            batch = torch.cat([batch, *extra])
        if cache is not None:  # the cached GEP features of the same frames (computed without jitter)
            index = starts[batch[keys.EPISODE]] + batch[keys.STEP].reshape(-1)
            batch.set(keys.GEP_FEATURES, cache[index.numpy()])
        return batch

    loss = FlowMatchingLoss(actor, pose_ignore=pose_ignore, keypoint_objects=keypoint_objects,
                            keypoint_weight=train_config.pose_keypoint_weight)

    def augment(batch: TensorDictBase, generator: torch.Generator) -> TensorDictBase:
        for cam in config.camera_names:
            batch.set(keys.image_key(cam), jitter(batch.get(keys.image_key(cam)), generator=generator))
        return loss.draw_sample_randomness(batch, generator)

    validate = None
    if val_episodes:
        val_batch = held_out_batch(store, config, val_episodes)
        if cache is not None:
            index = starts[val_batch[keys.EPISODE]] + val_batch[keys.STEP].reshape(-1)
            val_batch.set(keys.GEP_FEATURES, cache[index.numpy()])

        from geoalign_rl.envs.aloha import pose_bodies

        # each object's error by name too (the first is not always the grasped one), where the layout names them
        bodies = pose_bodies(pose_layout[0]) if pose_layout else {}
        if config.object_pose_dim and not bodies and ctx.is_main:
            log.info("the held-out position error is the first object's only: %s", no_layout or "no body in the layout")

        def validate(module) -> dict[str, float]:
            out = {"val_action_error": open_loop_action_error(module.actor_network, val_batch)}
            if config.object_pose_dim:
                errors = position_errors_cm(module.actor_network, val_batch, [0, *bodies.values()]).mean(-1)
                out["val_object_position_error_cm"] = float(errors[0])
                out.update({f"val_position_error_cm_{body}": float(e) for body, e in zip(bodies, errors[1:])})
            return out

    groups = train_config.optimizer_groups(actor.parameter_groups())  # the training config owns the rates
    trainer = Trainer(loss, sample, train_config, run_dir, param_groups=groups, transform=augment,
                      show_progress=show_progress, distributed=ctx,
                      activation_bytes_per_sample=policy_activation_bytes(config, train_config.precision),
                      validate=validate, prefetch=_spare_core())
    demo_seeds = training_seeds([store, *pose_stores], init_from)  # before training: a bad record fails now
    if ctx.is_main:  # everything the run needs is built: a run that failed before here pinned nothing
        _pin_run_config(run_dir, run_settings)
    result = trainer.train()
    policy_dir = run_dir / "policy"
    if not ctx.is_distributed:
        if trainer.ema is not None:  # the moving average is the policy
            loss.load_state_dict(trainer.averaged_state_dict())
        save_policy(actor, policy_dir, demo_seeds=demo_seeds)
    elif ctx.is_main:  # the actor is wrapped or sharded: export the full weights of the final checkpoint
        export_run_policy(run_dir, policy_dir)
    ctx.barrier()
    if ctx.is_main:
        log.info("trained %s for %d steps, final loss %.4f: %s", config.variant, result["step"], result["loss"],
                 policy_dir)
    return policy_dir


def export_run_policy(run_dir: str | os.PathLike, out: str | os.PathLike) -> tuple[Path, int]:
    """Writes the policy of ``run_dir``'s resumable checkpoint (``checkpoints/last.pt``) to ``out``.

    The weights' moving average when the run keeps one (what training exports at its end), else the
    weights; a run still training gives the policy of its last checkpoint, to evaluate before it ends
    (``geoalign policy export RUN --out DIR``). Returns ``(out, step)``; a finished run's export equals
    its ``policy/``.

    Raises:
        FileNotFoundError: ``run_dir`` has no ``run.json`` or no checkpoint yet.
    """
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.checkpoint import save_policy
    from geoalign_rl.policy.config import GeoAlignConfig
    from geoalign_rl.policy.loss import FlowMatchingLoss

    run_dir = Path(run_dir)
    settings, last = run_dir / "run.json", run_dir / "checkpoints" / "last.pt"
    for path in (settings, last):
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: expected a `geoalign train --out` run with a checkpoint")
    run = json.loads(settings.read_text())
    config = GeoAlignConfig.from_dict(run["policy"])
    final = FlowMatchingLoss(make_policy(config, use_cached_features=bool(run.get("feature_cache"))))
    state = load_train_state(last)
    final.load_state_dict(state["model"])
    if "ema" in state:  # AveragedModel's state: "module.<name>" weights and n_averaged
        final.load_state_dict({k[len("module."):]: v for k, v in state["ema"].items() if k.startswith("module.")})
    stores = [run["demos"], *(entry["store"] for entry in run.get("pose_demos", []))]
    missing = [path for path in [*stores, *([run["init_from"]] if run.get("init_from") else [])]
               if not Path(path).is_dir()]
    if missing:
        log.warning("%s: %s are gone, so the exported policy records no demonstration seeds (evaluation will "
                    "not check them)", run_dir, ", ".join(missing))
        seeds = None
    else:
        seeds = training_seeds([DemoStore(path) for path in stores], run.get("init_from"))
    return save_policy(final.actor_network, out, demo_seeds=seeds), int(state["step"])


def training_seeds(stores, init_from: str | os.PathLike | None = None) -> dict[str, set[int]]:
    """The reset seeds of every episode in ``stores`` per task, with those the ``init_from`` policy was
    trained on: the seeds a policy trained on them has seen (:func:`~geoalign_rl.policy.checkpoint.save_policy`
    records them and evaluation refuses them)."""
    from geoalign_rl.policy.checkpoint import read_demo_seeds

    seeds: dict[str, set[int]] = {}
    for store in stores:
        for e in store.episodes:
            # a LIBERO import's "seed" is the file's demo index, not an env reset seed (its env starts
            # from init_states[seed % 50], which no demonstration started from)
            if e.seed >= 0 and e.extra.get("source") != "libero_hdf5":
                seeds.setdefault(e.task, set()).add(int(e.seed))
    if init_from is not None:
        for task, seen in (read_demo_seeds(init_from) or {}).items():
            seeds.setdefault(task, set()).update(seen)
    return seeds


def _open_pose_demos(pose_demos, pose_share, config, store, feature_cache):
    """``(stores, shares)``: the rollout stores that :func:`train_policy` mixes in and their shares of a
    batch (``([], [])`` without any), checked against the policy and the demonstrations; one clear
    error for a bad share or store."""
    from geoalign_rl.demos import DemoStore, DemoStoreError
    from geoalign_rl.demos.validate import check_frames

    if pose_demos is None:
        if pose_share:
            raise ConfigError(f"pose_share={pose_share!r} is invalid without pose_demos: expected 0 (or a rollout store)")
        return [], []
    paths = [pose_demos] if isinstance(pose_demos, (str, os.PathLike)) else list(pose_demos)
    shares = [pose_share] if isinstance(pose_share, (int, float)) else list(pose_share)
    if len(shares) != len(paths):
        raise ConfigError(f"pose_share={pose_share!r} is invalid: expected one share per rollout store "
                          f"({len(paths)}: {[str(p) for p in paths]})")
    if not (paths and all(isinstance(x, (int, float)) and 0 < x < 1 for x in shares) and sum(shares) < 1):
        raise ConfigError(f"pose_share={pose_share!r} is invalid: expected the share of each batch from each of "
                          f"{[str(p) for p in paths]}, each in (0, 1) and together below 1")
    if not config.object_pose_dim:
        raise ConfigError(f"pose_demos={[str(p) for p in paths]} is invalid for a policy without an object-pose "
                          "readout: its frames train the readout only (train with --object-pose-readout)")
    if feature_cache is not None:
        raise ConfigError(f"pose_demos={[str(p) for p in paths]} is invalid with a feature cache: the cache holds "
                          "the demonstrations' frames only (train without --feature-cache)")
    wanted = ["/".join(k) for k in [keys.image_key(c) for c in config.camera_names] + [keys.STATE]]
    stores = []
    for path in paths:
        pose_store = DemoStore(path)
        if not pose_store.num_episodes:
            raise DemoStoreError(f"{path} has no episodes: expected rollouts (geoalign demos rollouts)")
        problems = check_frames(pose_store, [e.index for e in pose_store.episodes])
        if problems:
            raise DemoStoreError(f"{path} cannot be trained on: {problems[0]} (`geoalign demos validate {path}`)")
        for key in wanted:
            mine, theirs = pose_store.schema.get(key), store.schema[key]
            if mine != theirs:
                raise ConfigError(f"{path} does not match the demonstrations: {key} is {mine} there, expected "
                                  f"{theirs} (record the rollouts with the policy's cameras, image size and oracle state)")
        zoom = _store_camera_zoom(pose_store, config.camera_names)
        if zoom != config.camera_zoom:
            raise ConfigError(f"{path} does not match the demonstrations: its frames were rendered with camera zoom "
                              f"{zoom}, expected {config.camera_zoom} (record the rollouts with a policy of this store, or collect with "
                              "the same --camera-zoom)")
        if {e.task for e in pose_store.episodes} - {e.task for e in store.episodes}:
            raise ConfigError(f"{path} holds tasks {sorted({e.task for e in pose_store.episodes})}: expected "
                              f"those of the demonstrations, {sorted({e.task for e in store.episodes})}")
        stores.append(pose_store)
    return stores, [float(x) for x in shares]


def _pose_rows(shares: Sequence[float], batch_size: int) -> list[int]:
    """The rows of a batch of ``batch_size`` that come from each rollout store: ``round(share * B)``, at least 1."""
    return [max(1, round(share * batch_size)) for share in shares]


def _load_initial_weights(actor, init_from) -> None:
    """Loads the weights of the policy at ``init_from`` into ``actor``, whose config must equal its own,
    except for ``pose_readout``, ``pose_keypoint_rays``, ``head_reads_images`` and the training-only
    ``pose_teacher_prob`` and ``pose_teacher_noise`` (how the head is taught, not what the weights are).

    - Another ``pose_readout`` (e.g. tokens -> keypoints): every other stage's weights and the source's pose
      normalization are loaded (the units its head was trained on); the readout starts fresh.
    - Another ``head_reads_images``: the source's object-pose stage (readout and pose normalization) is
      loaded; the semantic encoder and the head start fresh, with this run's own state and action
      normalization (fitted on its store), as a fresh head has no other to keep.
    - Both: only the pose normalization is loaded.
    - Another ``pose_keypoint_rays``: the keypoint readout's MLP input layer starts fresh (it reads other
      features); its trunk, keypoints and the rest of the MLP are loaded."""
    from geoalign_rl.policy.checkpoint import load_policy

    source = load_policy(init_from, single="init_from")
    mine, theirs = actor.config.to_dict(), source.config.to_dict()
    changed = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
    may_differ = {"pose_readout", "pose_keypoint_rays", "head_reads_images", "pose_teacher_prob", "pose_teacher_noise"}
    if set(changed) - may_differ:
        raise ConfigError(f"init_from={str(init_from)!r} is invalid: its policy config differs from the run's in "
                          f"{changed} (expected the same policy settings, e.g. the flags it was trained with; only "
                          f"{sorted(may_differ)} may differ)")
    fresh = []  # the state-dict prefixes this run starts fresh
    if "head_reads_images" in changed:
        fresh += [f"module.{stage}." for stage in (keys.PREPROCESS_STAGE, keys.SEMANTIC_STAGE, keys.HEAD_STAGE,
                                                   keys.POSTPROCESS_STAGE)]
    pose = f"module.{keys.POSE_STAGE}."
    kept = {f"{pose}module.readout.mean", f"{pose}module.readout.std"}  # the units the source's head was trained on
    weights = source.state_dict()
    mine_weights = actor.state_dict()

    def is_fresh(name: str) -> bool:
        if "pose_keypoint_rays" in changed and name.startswith(f"{pose}module.readout.mlp.0."):
            return True  # the MLP's input layer reads other features; the trunk's keypoints stay
        return any(name.startswith(p) for p in fresh) or ("pose_readout" in changed and name.startswith(pose)
                                                           and name not in kept)

    weights = {k: v for k, v in weights.items() if not is_fresh(k)}
    weights.update({k: v for k, v in mine_weights.items() if is_fresh(k)})
    if fresh or "pose_readout" in changed:
        log.info("starting from the weights of %s; fresh: %s", init_from,
                 sorted({k.split(".")[1] for k in mine_weights if is_fresh(k)}))
    else:
        log.info("starting from the weights of %s", init_from)
    actor.load_state_dict(weights)


def _store_camera_zoom(store: DemoStore, cameras: tuple[str, ...]) -> dict[str, float]:
    """The zoom its collection recorded for ``cameras`` (``demos collect --camera-zoom``, or the policy's
    for rollouts, ``record_rollouts``; ``{}``: none)."""
    collection = store.manifest.get("collection", {})
    zoom = (collection["rollouts"] if "rollouts" in collection else collection.get("collect", {})).get("camera_zoom") or {}
    return {c: float(z) for c, z in zoom.items() if c in cameras}


def _check_store(config, store) -> None:
    """Raises :class:`ConfigError` naming both sides when a resolved policy config does not fit ``store``."""
    schema = store.schema
    problems = []
    missing = [c for c in config.camera_names if c not in store.cameras]
    if missing:
        problems.append(f"cameras {missing} are not in the store, which has {store.cameras}")
    elif config.camera_names:
        shape = schema["/".join((*keys.IMAGE, config.camera_names[0]))]["shape"]  # [3, H, W]
        if tuple(config.image_size) != (int(shape[1]), int(shape[2])):
            problems.append(f"image size: store {(int(shape[1]), int(shape[2]))} vs config.image_size {config.image_size}")
    state_dim, action_dim = int(schema["/".join(keys.STATE)]["shape"][-1]), int(schema[keys.ACTION]["shape"][-1])
    if state_dim != config.state_dim + config.object_pose_dim:
        problems.append(f"state dim: store {state_dim} vs config.state_dim {config.state_dim} "
                        f"+ config.object_pose_dim {config.object_pose_dim}")
    if action_dim != config.action_dim:
        problems.append(f"action dim: store {action_dim} vs config.action_dim {config.action_dim}")
    zoom = _store_camera_zoom(store, config.camera_names)
    if zoom != config.camera_zoom:
        problems.append(f"camera zoom: store {zoom} vs config.camera_zoom {config.camera_zoom}")
    if problems:
        raise ConfigError(f"the policy config does not fit the demonstrations in {store.root}: " + "; ".join(problems)
                          + " (policy_config_for_store fits one to them)")


def _drop_retired_policy_fields(run_dir: Path) -> None:
    """Rewrites a ``run.json`` started by older code without the policy fields that no longer exist
    (``GeoAlignConfig.RETIRED_FIELDS``: optimizer settings the run never read) and with the fields added
    since at the value older code behaved as (``GeoAlignConfig.ADDED_FIELDS``), so the run resumes."""
    from geoalign_rl.atomic import atomic_write_text
    from geoalign_rl.policy.config import GeoAlignConfig

    path = run_dir / "run.json"
    try:
        saved = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return  # nothing to migrate (an unreadable file is refused by the pin)
    from geoalign_rl.training.config import TrainConfig

    policy = saved.get("policy") if isinstance(saved, dict) else None
    train = saved.get("train") if isinstance(saved, dict) else None
    new_train = {**TrainConfig.ADDED_FIELDS, **train} if isinstance(train, dict) else train
    if not isinstance(policy, dict) or (GeoAlignConfig.upgraded(policy) == policy and new_train == train):
        return
    saved["policy"] = GeoAlignConfig.upgraded(policy)
    if isinstance(train, dict):
        saved["train"] = new_train
    log.info("%s: dropping the policy's retired fields %s (TrainConfig owns them), adding %s at their old behaviour",
             path, sorted(set(policy) & set(GeoAlignConfig.RETIRED_FIELDS)),
             sorted((set(GeoAlignConfig.ADDED_FIELDS) - set(policy)) | (set(new_train or {}) - set(train or {}))))
    atomic_write_text(path, json.dumps(saved, indent=2))


def _spare_core() -> bool:
    """Whether a core is left beside torch's intra-op threads, for making the next batch meanwhile
    (``sample`` and ``augment`` draw only from the data generator, as ``Trainer(prefetch=True)`` needs)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return torch.get_num_threads() < cores


def split_episodes(store, val_episodes: int) -> tuple[list[int], list[int]]:
    """``(train, held_out)`` episode indices: the last ``val_episodes`` successful episodes of each task
    are held out (``[]`` when 0). Every task keeps at least one training episode.

    >>> class S: episodes = [type("E", (), dict(index=i, task="t", success=True))() for i in range(5)]
    >>> split_episodes(S(), 2)
    ([0, 1, 2], [3, 4])
    """
    by_task: dict[str, list[int]] = {}
    for e in store.episodes:
        if e.success:
            by_task.setdefault(e.task, []).append(e.index)
    train, held = [], []
    for task, indices in by_task.items():
        if val_episodes and len(indices) <= val_episodes:
            raise ConfigError(f"TrainConfig.val_episodes={val_episodes} is invalid for {task!r}: the store has only "
                              f"{len(indices)} successful episodes of it (keep at least one for training)")
        cut = len(indices) - val_episodes
        train += indices[:cut]
        held += indices[cut:]
    return sorted(train), sorted(held)


def split_object_pose(batch: TensorDictBase, config) -> TensorDictBase:
    """``batch`` with its stored state split for a policy with an object-pose readout: the first
    ``config.state_dim`` entries stay :data:`~geoalign_rl.keys.STATE`, the ``config.object_pose_dim``
    after them (the oracle poses) become :data:`~geoalign_rl.keys.OBJECT_POSE`; unchanged without one."""
    if not config.object_pose_dim:
        return batch
    full = batch.get(keys.STATE)
    want = config.state_dim + config.object_pose_dim
    if full.shape[-1] != want:
        raise ConfigError(f"the stored state has {full.shape[-1]} entries: expected state_dim + object_pose_dim = {want}")
    batch.set(keys.OBJECT_POSE, full[..., config.state_dim:].clone())
    batch.set(keys.STATE, full[..., : config.state_dim].clone())
    return batch


def readout_only(batch: TensorDictBase) -> TensorDictBase:
    """``batch`` with every action step flagged as padding: its frames then train the object-pose readout
    only (``loss_pose``), never the flow head (the masked flow loss skips them), as the rollouts of
    ``train_policy(pose_demos=...)`` must: the actions a learner executed are no expert labels."""
    batch.set(keys.ACTION_IS_PAD, torch.ones_like(batch.get(keys.ACTION_IS_PAD)))
    return batch


@torch.no_grad()
def object_position_error_cm(actor, batch: TensorDictBase, reduce: bool = True) -> float | torch.Tensor:
    """Mean distance (cm) between the readout's predicted and the true position of the first task object
    (the pose's first three entries, ``x, y, z`` in metres in ALOHA's oracle layout) over ``batch``
    (``reduce=False``: the distance of each sample, ``[*B]``)."""
    error = position_errors_cm(actor, batch, [0])[0]  # [*B]
    return float(error.mean()) if reduce else error


@torch.no_grad()
def position_errors_cm(actor, batch: TensorDictBase, offsets: Sequence[int]) -> torch.Tensor:
    """``[len(offsets), *B]``: the distance (cm) between the readout's predicted and the true position of each
    object whose ``x, y, z`` start at an entry of ``offsets`` in the pose (:func:`oracle_pose_layout` and
    :func:`geoalign_rl.envs.aloha.pose_bodies` name them), from one pass of the policy over ``batch``."""
    td = batch.exclude(keys.ACTION_CHUNK, keys.OBJECT_POSE)
    for stage in actor.conditioning_stages():
        td = stage(td)
    pred = actor.stage(keys.POSE_STAGE).readout.denormalize(td.get(keys.OBJECT_POSE_NORMALIZED))  # [*B, P]
    true = batch.get(keys.OBJECT_POSE)  # [*B, P]
    return torch.stack([100 * (pred[..., o:o + 3] - true[..., o:o + 3]).norm(dim=-1) for o in offsets])


def oracle_pose_layout(store, config) -> tuple[tuple[str, ...], dict[str, int]]:
    """``(names, orders)`` for a policy with an object-pose readout trained on ``store``: the name of each
    pose entry (the oracle env's ``state_layout`` after the joint state) and ``{layout prefix: n}`` of the
    bodies seen modulo a turn (``oracle_yaw_symmetry``), from the oracle env of the store's one ALOHA task
    (built without cameras, with the TCP entries when the store has them). A :class:`ConfigError` says why
    there is none: no readout, other tasks, an env that cannot be built, or another layout."""
    tasks = sorted({e.task for e in store.episodes})
    if not config.object_pose_dim:
        raise ConfigError("the policy has no object-pose readout (expected --object-pose-readout)")
    if len(tasks) != 1 or not tasks[0].startswith("aloha/"):
        raise ConfigError(f"the store holds tasks {tasks}: expected one ALOHA task, whose oracle layout names "
                          "the pose entries")
    from geoalign_rl.tasks import make_env

    oracle_tcp = bool(store.manifest.get("collection", {}).get("collect", {}).get("oracle_tcp"))
    try:
        env = make_env(tasks[0], oracle=True, oracle_tcp=oracle_tcp, cameras=(), depth=False)
    except (ImportError, OSError, ValueError) as e:
        raise ConfigError(f"the oracle env of {tasks[0]} cannot be built ({type(e).__name__}: {e})") from e
    try:
        layout, orders = tuple(env.state_layout)[config.state_dim:], dict(env.oracle_yaw_symmetry)
    finally:
        env.close()
    if len(layout) != config.object_pose_dim:
        raise ConfigError(f"the oracle layout of {tasks[0]} has {len(layout)} pose entries, the readout "
                          f"{config.object_pose_dim}: a store of another layout")
    return layout, orders


def held_out_batch(store, config, episodes: list[int], frames: int = 256) -> TensorDictBase:
    """The fixed held-out frames the training logs ``val_action_error`` on: ``frames`` chunks evenly spaced
    over the ``episodes`` of ``store`` (:func:`split_episodes`'s held-out ones), read as ``config``'s policy does."""
    from geoalign_rl.demos import ActionChunkSampler

    sampler = ActionChunkSampler(store, horizon=config.horizon, obs_keys=config.observation_keys(), episodes=episodes)
    rows = sampler.rows[torch.linspace(0, len(sampler) - 1, min(frames, len(sampler))).long()]
    return split_object_pose(sampler.sample_at(rows), config)


@torch.no_grad()
def open_loop_action_error(actor, batch: TensorDictBase) -> float:
    """Mean ``|sampled chunk - demonstrated chunk|`` over the unpadded steps of ``batch``, in action units.

    The chunk is sampled as at evaluation (deterministic exploration: the config's initial noise),
    from each frame's own observation: an open-loop check that needs no simulator.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        pred = actor(batch.exclude(keys.ACTION_CHUNK)).get(keys.ACTION_CHUNK)  # [N, H, A]
    target = batch.get(keys.ACTION_CHUNK)  # [N, H, A]
    valid = ~batch.get(keys.ACTION_IS_PAD)  # [N, H]
    return float((pred - target).abs()[valid].mean())


def _pin_run_config(run_dir: Path, run: dict[str, Any], write: bool = True) -> None:
    """Refuses a resume of ``run_dir`` with other settings than its ``run.json``; writes ``run.json``
    (atomically) when there is none and ``write`` (once the run starts: a run that fails to start
    leaves its directory free for the corrected settings)."""
    pin_settings(run_dir / "run.json", run, indent=2, write=write,
                 refusal="{dir} holds a run with other settings ({changed} differ): "
                         "use a new run directory, or the same settings to resume")
