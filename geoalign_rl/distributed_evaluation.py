"""Evaluation over many workers on an existing engine: Ray tasks or a Slurm job array (submitit).

The unit of work is an episode shard: shard ``i`` of ``n`` runs the seeds whose index is ``i``
modulo ``n`` (:func:`~geoalign_rl.evaluation.evaluate_to_log` with ``shard=(i, n)``) and appends
them to its own log ``OUT/episodes.shard-i-of-n.jsonl``. Shards share no state, and their logs merge
with :func:`~geoalign_rl.reporting.episode_log.merge_logs` (each episode once), so a shard that
fails or is preempted is simply run again: it resumes its log. :func:`run_shards` runs the shards

* on **Ray** (``engine="ray"``): one task per shard, on a local Ray instance started here (one CPU
  per shard) or on a running cluster (``address``, or ``RAY_ADDRESS``, e.g. ``"auto"`` on a node of it);
* on **Slurm** (``engine="slurm"``): a submitit job array, one array task per shard, writing its
  logs under ``OUT/slurm/``. ``slurm_cluster="local"`` runs the same array as local processes
  (submitit's ``LocalExecutor``: a test of the route without Slurm).

``geoalign eval --workers N --engine ray|slurm`` calls :func:`evaluate_sharded`: every worker receives
the :class:`~geoalign_rl.evaluation_job.EvaluationJob` with its shard and runs it
(:func:`~geoalign_rl.evaluation_job.run_evaluation`), and the merged report is written once.

Example:
    >>> run_shards(divmod, 2, engine="inline")  # fn(i, n) per shard, here in this process
    [(0, 0), (0, 1)]
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import os
import shutil
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from geoalign_rl.progress import get_logger

if TYPE_CHECKING:
    from geoalign_rl.evaluation_job import EvaluationJob

__all__ = ["ENGINES", "run_shards", "evaluate_sharded", "evaluate_shard"]

log = get_logger(__name__)

ENGINES = ("ray", "slurm", "inline")


def _require(module: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise RuntimeError(f"this evaluation engine needs {module!r}: pip install 'geoalign-rl[distributed]'")


def run_shards(
    fn: Callable[[int, int], Any],
    num_shards: int,
    *,
    engine: str = "ray",
    address: str | None = None,
    cpus_per_shard: float = 1.0,
    gpus_per_shard: float = 0.0,
    folder: str | os.PathLike | None = None,
    slurm_cluster: str = "slurm",
    slurm_parameters: dict[str, Any] | None = None,
) -> list[Any]:
    """Runs ``fn(i, num_shards)`` for every shard ``i`` on ``engine``; returns the results in shard order.

    ``fn`` must be picklable (a module-level function or a ``functools.partial`` of one).

    Args:
        engine: ``"ray"``, ``"slurm"`` (submitit) or ``"inline"`` (one after the other, here).
        address: Ray cluster address (``None``: ``RAY_ADDRESS`` if set, else a local instance with
            ``num_shards * cpus_per_shard`` CPUs, shut down at the end).
        cpus_per_shard, gpus_per_shard: resources of each Ray task / Slurm array task.
        folder: where submitit writes job scripts and logs (required for ``"slurm"``).
        slurm_cluster: ``"slurm"`` (needs ``sbatch``), ``"local"`` (local processes) or ``"debug"``
            (in this process), submitit's executors.
        slurm_parameters: extra ``executor.update_parameters`` values, e.g.
            ``{"slurm_partition": "gpu", "timeout_min": 240}``.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine={engine!r} is invalid: expected one of {ENGINES}")
    if num_shards < 1:
        raise ValueError(f"num_shards={num_shards} is invalid: expected at least 1")
    if engine == "inline":
        return [fn(i, num_shards) for i in range(num_shards)]
    if engine == "ray":
        return _run_ray(fn, num_shards, address, cpus_per_shard, gpus_per_shard)
    return _run_submitit(fn, num_shards, folder, slurm_cluster, cpus_per_shard, gpus_per_shard, slurm_parameters)


def _run_ray(fn, num_shards, address, cpus, gpus) -> list[Any]:
    _require("ray")
    import ray

    started = not ray.is_initialized()
    if started:
        address = address or os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address, log_to_driver=True)
        else:  # a local instance just big enough to run every shard at once
            ray.init(num_cpus=max(1, int(num_shards * cpus + 0.999)), num_gpus=None, include_dashboard=False,
                     log_to_driver=True)
    try:
        task = ray.remote(num_cpus=cpus, num_gpus=gpus)(_call)
        return ray.get([task.remote(fn, i, num_shards) for i in range(num_shards)])
    finally:
        if started:
            ray.shutdown()


def _call(fn: Callable[[int, int], Any], shard: int, num_shards: int) -> Any:
    return fn(shard, num_shards)


def _run_submitit(fn, num_shards, folder, cluster, cpus, gpus, parameters) -> list[Any]:
    _require("submitit")
    import submitit

    if folder is None:
        raise ValueError("the slurm engine needs a folder for submitit's job scripts and logs")
    if cluster not in ("slurm", "local", "debug"):
        raise ValueError(f"slurm_cluster={cluster!r} is invalid: expected 'slurm', 'local' or 'debug'")
    if cluster == "slurm" and shutil.which("sbatch") is None:
        raise RuntimeError("engine 'slurm' needs Slurm (no sbatch on this machine): run it on a cluster login "
                           "node, or use engine 'ray' here")
    executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
    resources: dict[str, Any] = {"cpus_per_task": max(1, int(cpus))}
    if gpus:
        resources["gpus_per_node"] = int(gpus)
    if cluster == "slurm":
        resources["slurm_array_parallelism"] = num_shards
    executor.update_parameters(**{**resources, **(parameters or {})})
    jobs = executor.map_array(fn, list(range(num_shards)), [num_shards] * num_shards)
    log.info("submitted %d shard jobs (%s): %s", num_shards, cluster, ", ".join(j.job_id for j in jobs))
    return [job.result() for job in jobs]


# -- geoalign eval --workers N ----------------------------------------------------------------
def evaluate_shard(job: EvaluationJob, shard: int, num_shards: int) -> int:
    """Runs shard ``shard`` of ``num_shards`` of ``job`` into its own log (no report); returns 0 when done."""
    from geoalign_rl.evaluation_job import run_evaluation

    run_evaluation(dataclasses.replace(job, shard=(shard, num_shards)), report=False)
    return 0


def evaluate_sharded(
    job: EvaluationJob,
    workers: int,
    *,
    engine: str = "ray",
    address: str | None = None,
    slurm_parameters: dict[str, Any] | None = None,
) -> str:
    """Runs ``job`` over ``workers`` shards on ``engine`` (see :func:`run_shards`); returns the report.

    Every shard runs the job with its shard ``(i, workers)`` into its own log; the report is written
    once, from the merged logs, after all shards are done. This process holds the lock of ``job.out``
    meanwhile, and each shard the lock of its own log.
    """
    from geoalign_rl.evaluation_job import evaluation_lock, write_report

    if job.shard != (0, 1):
        raise ValueError(f"job.shard={job.shard} is invalid: expected (0, 1), a whole job to shard over "
                         f"{workers} workers")
    with evaluation_lock(job):
        run_shards(functools.partial(evaluate_shard, job), workers, engine=engine, address=address,
                   folder=job.out / "slurm", slurm_parameters=slurm_parameters)
        return write_report(job.out)
