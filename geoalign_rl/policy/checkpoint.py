"""Policy checkpoints: safetensors weights next to the config that built them.

A checkpoint is a directory::

    model.safetensors   every parameter and persistent buffer of the actor (processor statistics included)
    config.json         {"format": ..., "config": GeoAlignConfig.to_dict()} (the variant is in the config),
                        and "demo_seeds": {task: [[first, last], ...]}, the reset seeds of the demonstrations
                        the weights were trained on (written by training; evaluation refuses to score them)

Both files are written atomically (temporary file, then ``os.replace``). Loading rebuilds the
actor from ``config.json`` and loads the weights strictly; a weight file that does not fit the
config (missing, unexpected or differently shaped tensors) is refused with a message listing them.
Nothing is unpickled.

A *composed* checkpoint (perception, then control: :class:`~geoalign_rl.policy.composed_policy.ComposedPolicy`,
written by :func:`save_composed`) is a directory holding two whole checkpoints, ``reader/`` and
``controller/``, beside a ``config.json`` of format :data:`COMPOSED_FORMAT` that names each part's weights
by sha256. :func:`load_policy`, :func:`read_demo_seeds` and :func:`weights_digest` take either kind.

A checkpoint is self-contained: ``model.safetensors`` holds the GEP backbone too, so the GEP files
named in the config (``gep_checkpoint``, ``gep_base_checkpoint``, often relative to where training
ran) are kept only as provenance and never read when loading; the directory loads from anywhere.

Example:
    >>> import tempfile
    >>> from geoalign_rl.policy.actor import make_policy, tiny_config
    >>> actor = make_policy(tiny_config(), variant="rgb_only")
    >>> with tempfile.TemporaryDirectory() as d:
    ...     _ = save_policy(actor, d)
    ...     again = load_policy(d)
    >>> again.config.variant
    'rgb_only'
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from geoalign_rl.atomic import atomic_write, atomic_write_text
from geoalign_rl.config import CheckpointMismatchError, ConfigError
from geoalign_rl.models.weights import state_dict_differences
from geoalign_rl.policy.actor import GeoAlignActor, make_policy
from geoalign_rl.policy.config import GeoAlignConfig
from geoalign_rl.run_dir import file_sha256

__all__ = ["save_policy", "load_policy", "load_weights", "read_config", "read_demo_seeds", "seed_ranges",
           "demo_seed_overlap",
           "weights_digest", "checkpoint_dir", "save_composed", "is_composed", "CheckpointMismatchError", "FORMAT",
           "COMPOSED_FORMAT"]

FORMAT = "geoalign_rl.policy/1"
COMPOSED_FORMAT = "geoalign_rl.policy.composed/1"
COMPOSED_PARTS = ("reader", "controller")
WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def save_policy(actor: GeoAlignActor, directory: str | os.PathLike,
                demo_seeds: dict[str, set[int]] | None = None) -> Path:
    """Writes ``model.safetensors`` and ``config.json`` of ``actor`` into ``directory``; returns it.

    ``demo_seeds`` (task -> reset seeds of the demonstrations trained on) goes into ``config.json``
    as ranges, so that an evaluation can refuse those seeds (:func:`read_demo_seeds`).
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in actor.state_dict().items()}
    atomic_write(directory / WEIGHTS, lambda p: save_file(state, p, metadata={"format": FORMAT}))
    meta = {"format": FORMAT, "config": actor.config.to_dict()}
    if demo_seeds is not None:
        meta["demo_seeds"] = {task: [list(r) for r in seed_ranges(seeds)] for task, seeds in sorted(demo_seeds.items())}
    atomic_write_text(directory / CONFIG, json.dumps(meta, indent=2) + "\n")
    return directory


def seed_ranges(seeds) -> list[tuple[int, int]]:
    """Sorted integer seeds as inclusive ``(first, last)`` runs.

    Example:
        >>> seed_ranges({4, 0, 1, 2, 7, 8})
        [(0, 2), (4, 4), (7, 8)]
    """
    out: list[tuple[int, int]] = []
    for seed in sorted({int(s) for s in seeds}):
        if out and seed == out[-1][1] + 1:
            out[-1] = (out[-1][0], seed)
        else:
            out.append((seed, seed))
    return out


def demo_seed_overlap(seen, first: int, count: int, task: str | None = None,
                      what: str = "the policy's demonstrations") -> str | None:
    """``None`` when the seeds ``first .. first + count - 1`` miss the demonstration seeds ``seen``; else
    what they hold (of ``task``, when given; ``what`` names whose seeds ``seen`` are), for an error
    message: the owner of its wording, which evaluation and fine-tuning use.

    Example:
        >>> demo_seed_overlap({0, 1, 2, 1040, 1041}, 1000, 40) is None
        True
        >>> demo_seed_overlap({0, 1, 2, 1040, 1041}, 1000, 50)
        "seeds 1000-1049 include 2 seeds of the policy's demonstrations (1040-1041; they used 5 seeds in 0-1041)"
    """
    seen = {int(s) for s in seen}
    overlap = seen.intersection(range(first, first + count))
    if not overlap:
        return None
    runs = [f"{a}-{b}" if a < b else str(a) for a, b in seed_ranges(overlap)]
    shown = ", ".join(runs[:4]) + (", ..." if len(runs) > 4 else "")
    of = f" of {task}" if task else ""
    return (f"seeds {first}-{first + count - 1}{of} include {len(overlap)} seed{'s' if len(overlap) > 1 else ''} of "
            f"{what} ({shown}; they used {len(seen)} seeds in {min(seen)}-{max(seen)})")


def read_demo_seeds(directory: str | os.PathLike) -> dict[str, set[int]] | None:
    """The demonstration seeds a checkpoint was trained on, per task: its config.json's record, or for a
    shipped policy without one its :data:`~geoalign_rl.pretrained.SHIPPED_POLICIES` entry's
    ``demo_seeds``; ``None`` when neither says (checkpoints written before the record existed)."""
    from geoalign_rl.pretrained import SHIPPED_POLICIES

    if is_composed(directory):  # both parts' seeds, resolved when composed (None: a part had no record)
        path, meta = _load_meta(directory)
        if meta.get("demo_seeds") is None:
            return None
        return _seed_sets(meta["demo_seeds"], path)
    path, meta = _read_meta(directory)
    if "demo_seeds" not in meta:
        here = path.parent.resolve()
        for entry in SHIPPED_POLICIES.values():
            if entry.path.resolve() == here:
                return {entry.task: set(range(entry.demo_seeds[0], entry.demo_seeds[1] + 1))}
        return None
    return _seed_sets(meta["demo_seeds"], path)


def _seed_sets(ranges, path: Path) -> dict[str, set[int]]:
    """``{task: seeds}`` of a config.json's ``demo_seeds`` record (``{task: [[first, last], ...]}``), checked."""
    if not isinstance(ranges, dict):
        raise ConfigError(f"{path}: demo_seeds is {ranges!r}: expected {{task: [[first, last], ...]}}")
    out: dict[str, set[int]] = {}
    for task, runs in ranges.items():
        ok = isinstance(runs, list) and all(isinstance(r, list) and len(r) == 2 and all(isinstance(v, int) for v in r)
                                            and r[0] <= r[1] for r in runs)
        if not ok:
            raise ConfigError(f"{path}: demo_seeds[{task!r}] is {runs!r}: expected [[first, last], ...] with first <= last")
        out[task] = {seed for first, last in runs for seed in range(first, last + 1)}
    return out


def checkpoint_dir(path: str | os.PathLike) -> Path:
    """The checkpoint directory that ``path`` names: the directory itself, or the directory of the
    ``model.safetensors`` (or ``config.json``) given instead. Every loader here accepts either.

    Example:
        >>> checkpoint_dir("runs/a/policy/model.safetensors").as_posix()
        'runs/a/policy'
    """
    path = Path(path)
    if path.name in (WEIGHTS, CONFIG) and not path.is_dir():
        return path.parent
    if path.is_file():
        raise ConfigError(f"{path} is not a policy checkpoint: expected its directory (holding {CONFIG} and "
                          f"{WEIGHTS}) or the {WEIGHTS} inside it")
    return path


def _load_meta(directory: str | os.PathLike) -> tuple[Path, dict]:
    """``(path, contents)`` of a checkpoint's ``config.json``, of either format."""
    directory = checkpoint_dir(directory)
    path = directory / CONFIG
    if not path.is_file():
        hint = f" (a training run's is {directory / 'policy'})" if (directory / "policy" / CONFIG).is_file() else ""
        raise FileNotFoundError(f"{path} does not exist: expected a checkpoint directory written by save_policy{hint}")
    meta = json.loads(path.read_text())
    if meta.get("format") not in (FORMAT, COMPOSED_FORMAT):
        raise ConfigError(f"{path} has format {meta.get('format')!r}: expected {FORMAT!r} (or {COMPOSED_FORMAT!r})")
    return path, meta


def _read_meta(directory: str | os.PathLike) -> tuple[Path, dict]:
    """``(path, contents)`` of a single policy's ``config.json``, its format checked."""
    path, meta = _load_meta(directory)
    if meta["format"] != FORMAT:
        raise ConfigError(f"{path} is a composed policy (a reader and a controller, {COMPOSED_FORMAT!r}): expected "
                          f"one policy's checkpoint ({FORMAT!r}) here; give its reader/ or controller/")
    return path, meta


def _format_of(directory: Path) -> str | None:
    """The ``format`` of ``directory``'s config.json, whatever it is (``None``: no readable one), for
    files that only need to know whether it is composed (a fine-tuned run's parts have their own formats)."""
    try:
        return json.loads((directory / CONFIG).read_text()).get("format")
    except (OSError, ValueError, AttributeError):
        return None


def is_composed(directory: str | os.PathLike) -> bool:
    """Whether ``directory`` is a composed checkpoint (:func:`save_composed`)."""
    return _load_meta(directory)[1]["format"] == COMPOSED_FORMAT


def _composed_parts(directory: str | os.PathLike) -> dict[str, Path]:
    """``{"reader": dir, "controller": dir}`` of a composed checkpoint, each part's weights checked
    against the sha256 its ``config.json`` records."""
    path, meta = _load_meta(directory)
    parts = meta.get("parts")
    if not isinstance(parts, dict) or sorted(parts) != sorted(COMPOSED_PARTS):
        raise ConfigError(f"{path}: parts is {parts!r}: expected {{'reader': sha256, 'controller': sha256}}")
    out = {}
    for name in COMPOSED_PARTS:
        part = path.parent / name
        digest = weights_digest(part)
        if digest != parts[name]:
            raise CheckpointMismatchError(f"{part / WEIGHTS} has sha256 {digest}: expected {parts[name]}, the weights "
                                          f"the composed policy {path.parent} was made with")
        out[name] = part
    return out


def _symmetric_yaw(spec: dict | None, source: str | os.PathLike):
    """The :class:`~geoalign_rl.policy.symmetric_yaw.SymmetricYaw` of a composed checkpoint's record (``None``: none)."""
    from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

    if spec is None:
        return None
    ok = (isinstance(spec, dict) and isinstance(spec.get("layout"), (list, tuple))
          and all(isinstance(n, str) for n in spec["layout"]) and isinstance(spec.get("orders"), dict)
          and all(isinstance(n, int) and not isinstance(n, bool) for n in spec["orders"].values()))
    if not ok:
        raise ConfigError(f"{source}: symmetric_yaw is {spec!r}: expected {{'layout': [entry names], "
                          "'orders': {prefix: n}}")
    return SymmetricYaw(spec["layout"], spec["orders"])


def save_composed(reader: str | os.PathLike, controller: str | os.PathLike, directory: str | os.PathLike,
                  symmetric_yaw: dict | None = None) -> Path:
    """Writes the composed checkpoint of the ``reader`` and ``controller`` checkpoints into ``directory``
    (both copied whole, so it loads from anywhere); returns it. The pair is built once first, so a pair
    that does not compose (:class:`~geoalign_rl.policy.composed_policy.ComposedPolicy`) writes nothing.
    ``symmetric_yaw`` is ``{"layout": [pose entry names], "orders": {prefix: n}}``
    (:class:`~geoalign_rl.policy.symmetric_yaw.SymmetricYaw`'s arguments; ``None`` or no orders: none).

    Example:
        >>> import tempfile
        >>> from geoalign_rl.policy.actor import make_policy, tiny_config
        >>> reader = make_policy(tiny_config(variant="rgb_only", object_pose_dim=3))
        >>> controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), oracle_state=True,
        ...                                      state_dim=reader.config.state_dim + 3))
        >>> with tempfile.TemporaryDirectory() as d:
        ...     _ = save_policy(reader, f"{d}/r"); _ = save_policy(controller, f"{d}/c")
        ...     policy = load_policy(save_composed(f"{d}/r", f"{d}/c", f"{d}/composed"))
        >>> type(policy).__name__
        'ComposedPolicy'
    """
    import shutil

    from geoalign_rl.policy.composed_policy import ComposedPolicy

    sources = {"reader": checkpoint_dir(reader), "controller": checkpoint_dir(controller)}
    for name, source in sources.items():
        if is_composed(source):
            raise ConfigError(f"the {name} {source} is a composed policy: expected one policy's checkpoint")
    symmetric_yaw = symmetric_yaw if symmetric_yaw and symmetric_yaw.get("orders") else None
    if symmetric_yaw is not None:
        symmetric_yaw = {"layout": list(symmetric_yaw["layout"]), "orders": dict(symmetric_yaw["orders"])}
    ComposedPolicy(load_policy(sources["reader"]), load_policy(sources["controller"]),  # refuses a pair that does not fit
                   _symmetric_yaw(symmetric_yaw, directory))
    seeds = {name: read_demo_seeds(source) for name, source in sources.items()}  # before copying: shipped ones by path
    tasks = [set(s) for s in seeds.values() if s]
    if len(tasks) == 2 and not tasks[0] & tasks[1]:
        raise ConfigError(f"the reader was trained on {sorted(tasks[0])} and the controller on {sorted(tasks[1])}: "
                          "expected policies of the same task")
    meta = {"format": COMPOSED_FORMAT, "parts": {name: weights_digest(source) for name, source in sources.items()},
            "sources": {name: str(source.resolve()) for name, source in sources.items()}}
    if symmetric_yaw is not None:
        meta["symmetric_yaw"] = symmetric_yaw
    # the seeds either part's training saw (None, so evaluations warn, when a part has no record)
    meta["demo_seeds"] = None if any(s is None for s in seeds.values()) else {
        task: [list(r) for r in seed_ranges(set().union(*(s.get(task, set()) for s in seeds.values())))]
        for task in sorted(set().union(*seeds.values()))}
    directory = Path(directory)
    if (directory / CONFIG).exists():
        _, old = _load_meta(directory)
        same = old.get("format") == COMPOSED_FORMAT and all(old.get(k) == meta.get(k) for k in
                                                            ("parts", "symmetric_yaw", "demo_seeds"))
        if same:
            return directory  # this very composition is already written
        raise FileExistsError(f"{directory / CONFIG} exists and holds another composition (other weights or "
                              "settings): expected a new directory for the composed policy")
    directory.mkdir(parents=True, exist_ok=True)
    for name, source in sources.items():
        shutil.copytree(source, directory / name, dirs_exist_ok=True)
    atomic_write_text(directory / CONFIG, json.dumps(meta, indent=2) + "\n")  # last: a half-copied one has none
    _composed_parts(directory)  # the copies are the weights composed
    return directory


def read_config(directory: str | os.PathLike) -> GeoAlignConfig:
    """The :class:`GeoAlignConfig` stored in a checkpoint directory (or given by its weights file)."""
    return GeoAlignConfig.from_dict(_read_meta(directory)[1]["config"])


def _check_state(model: nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    missing, unexpected, wrong = state_dict_differences(model, state)
    shapes = [f"{k}: checkpoint {g} vs policy {e}" for k, g, e in wrong]
    if missing or unexpected or shapes:
        parts = []
        for title, items in (("missing", missing), ("unexpected", unexpected), ("shape mismatch", shapes)):
            if items:
                parts.append(f"{title} ({len(items)}): {', '.join(items[:5])}{' ...' if len(items) > 5 else ''}")
        raise CheckpointMismatchError(f"the weights in {source} do not match the policy config: " + "; ".join(parts))


# Config fields that say where weights came from, not what the network is: the weights in
# model.safetensors win, so a checkpoint loads whatever these paths are (or whether they still exist).
_PROVENANCE_FIELDS = ("gep_checkpoint", "gep_base_checkpoint")


def load_weights(actor: GeoAlignActor, directory: str | os.PathLike) -> GeoAlignActor:
    """Loads a checkpoint's weights into ``actor`` strictly, refusing a config or weight mismatch.

    The GEP file paths of the two configs (provenance only) may differ.
    """
    directory = checkpoint_dir(directory)
    saved = read_config(directory).to_dict()
    current = actor.config.to_dict()
    diff = sorted(d for d in _diff(saved, current) if d[0] not in _PROVENANCE_FIELDS)
    if diff:
        raise CheckpointMismatchError(
            f"checkpoint {directory} was saved with a different config: "
            + "; ".join(f"{k}: checkpoint {a!r} vs policy {b!r}" for k, a, b in diff[:8])
        )
    path = directory / WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: expected the weights written by save_policy")
    state = load_file(str(path))
    _check_state(actor, state, str(path))
    actor.load_state_dict(state, strict=True)
    return actor


def _diff(a: dict, b: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append((f"{prefix}{k}", va, vb))
    return out


def load_policy(directory: str | os.PathLike, *, single: str | None = None, **make_policy_kwargs) -> GeoAlignActor:
    """Rebuilds the actor from a checkpoint's config and loads its weights strictly.

    The GEP files the config names are not read (the backbone starts random and its weights come
    from ``model.safetensors``), so a checkpoint loads after they moved or were deleted; the
    returned actor's config still names them, as provenance. A composed checkpoint loads as a
    :class:`~geoalign_rl.policy.composed_policy.ComposedPolicy` of its two parts, unless ``single``
    names what needs one policy's network (e.g. ``"train --init-from"``): then it is refused.
    """
    directory = checkpoint_dir(directory)
    if is_composed(directory):
        if single:
            raise ConfigError(f"{directory} is a composed policy (a reader and a controller): {single} needs one "
                              f"policy's checkpoint; give its reader/ or controller/")
        from geoalign_rl.policy.composed_policy import ComposedPolicy

        parts = _composed_parts(directory)
        path, meta = _load_meta(directory)
        return ComposedPolicy(load_policy(parts["reader"], **make_policy_kwargs), load_policy(parts["controller"]),
                              _symmetric_yaw(meta.get("symmetric_yaw"), path))
    config = read_config(directory)
    unread = {name: None for name in _PROVENANCE_FIELDS}
    actor = make_policy(config.replace(**unread), **make_policy_kwargs)
    actor.config = actor.config.replace(**{name: getattr(config, name) for name in _PROVENANCE_FIELDS})
    return load_weights(actor, directory)


def weights_digest(directory: str | os.PathLike) -> str:
    """The sha256 (hex) of a checkpoint's ``model.safetensors``: which weights produced a result (of a
    composed checkpoint: ``"composed:"`` and its config.json's, which names both parts' and its settings)."""
    directory = checkpoint_dir(directory)
    if _format_of(directory) == COMPOSED_FORMAT:  # its config.json pins both parts and settings
        return "composed:" + file_sha256(directory / CONFIG)
    path = directory / WEIGHTS
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: expected the weights written by save_policy")
    return file_sha256(path)
