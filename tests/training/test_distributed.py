"""Data-parallel training: two ``torchrun`` processes (gloo, CPU) reach one process's weights, and resume.

The reference is one process training the tiny policy for 4 steps on a global batch of 4. The
two-process runs (DDP with gradient accumulation, FSDP2) train part of it, are resumed in one
process (and, for FSDP2, again in two), and must end on the same losses and weights.
"""

from __future__ import annotations

import csv
import functools
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from geoalign_rl.policy.actor import TINY_COMPONENTS
from geoalign_rl.training.behavior_cloning import train_policy
from geoalign_rl.training.config import TrainConfig
from geoalign_rl.training.distributed import DistributedContext, estimate_memory, policy_activation_bytes
from geoalign_rl.training.trainer import Trainer, load_train_state

STEPS = 4
# State dropout on, so that its per-sample draw is exercised too.
TINY = {**TINY_COMPONENTS, "head": {**TINY_COMPONENTS["head"], "state_dropout": 0.5}}

WORKER = textwrap.dedent("""
    import functools, sys
    from geoalign_rl.policy.actor import TINY_COMPONENTS
    from geoalign_rl.training.behavior_cloning import train_policy
    from geoalign_rl.training.config import TrainConfig
    from geoalign_rl.training.distributed import destroy_distributed, init_distributed
    from geoalign_rl.training.trainer import Trainer

    store, run, strategy, grad_accum, stop_after = sys.argv[1:6]
    ctx = init_distributed("cpu")
    assert ctx.world_size == 2 and ctx.backend == "gloo", ctx
    Trainer.train = functools.partialmethod(Trainer.train, stop_after=int(stop_after))
    cfg = TrainConfig.from_preset("tiny", steps={steps}, ckpt_every=2, log_every=1, strategy=strategy,
                                  grad_accum=int(grad_accum))
    tiny = {{**TINY_COMPONENTS, "head": {{**TINY_COMPONENTS["head"], "state_dropout": 0.5}}}}
    train_policy(store, run, train_config=cfg, show_progress=False, distributed=ctx, **tiny)
    destroy_distributed()
""").format(steps=STEPS)


@pytest.fixture(scope="module")
def store(aloha_shaped_store):
    """Three short episodes (14-D, two 28x28 cameras): with horizon 16 most chunks are padded."""
    return aloha_shaped_store


def config(**kw):
    return TrainConfig.from_preset("tiny", steps=STEPS, ckpt_every=2, log_every=1, **kw)


def train_here(store, run, stop_after=None, **kw):
    """One process, in this interpreter."""
    original = Trainer.train
    Trainer.train = functools.partialmethod(original, stop_after=stop_after)
    try:
        return train_policy(store, run, train_config=config(**kw), show_progress=False, **TINY)
    finally:
        Trainer.train = original


def torchrun(tmp_path, store, run, strategy, grad_accum, stop_after):
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           str(script), str(store), str(run), strategy, str(grad_accum), str(stop_after)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-6000:]


def losses(run):
    """step -> loss from the run's metrics (the last row of a step wins after a resume)."""
    with open(run / "scalars" / "loss.csv") as f:
        return {int(float(r[0])): float(r[1]) for r in csv.reader(f) if r}


def assert_same_weights(a, b):
    a, b = load_train_state(a / "checkpoints" / "last.pt")["model"], load_train_state(b / "checkpoints" / "last.pt")["model"]
    assert a.keys() == b.keys()
    for k in a:
        if not a[k].is_floating_point():
            assert torch.equal(a[k], b[k]), k
        elif k.endswith(("attn.k.bias", "in_proj_bias")):
            # Attention key biases get a zero gradient in exact arithmetic (softmax ignores them):
            # AdamW turns float rounding there into steps of up to lr. Bounded, not matched.
            assert (a[k] - b[k]).abs().max() <= 1e-3 * STEPS, k
        else:
            # AdamW's normalized step turns the round-off of a near-zero gradient into a step of up to
            # lr (1e-3 here): on a 2-core AMD EPYC, 2 of the 4,096 timestep-MLP weights (and 1 of 512
            # modulation weights) part by 1-3e-5 between the sharded and the one-process run, whose
            # losses agree to 1e-5. 1e-4 still catches a wrong shard or a missed step (>= 1e-3).
            torch.testing.assert_close(a[k], b[k], atol=1e-4, rtol=1e-4, msg=k)


@pytest.fixture(scope="module")
def reference(store, tmp_path_factory):
    """One process, all steps."""
    run = tmp_path_factory.mktemp("reference") / "run"
    train_here(store, run)
    return run


def test_ddp_two_processes_match_one_and_resume_in_one(store, reference, tmp_path):
    run = tmp_path / "ddp"
    torchrun(tmp_path, store, run, "ddp", grad_accum=2, stop_after=2)  # micro-batches of 1 per rank
    assert load_train_state(run / "checkpoints" / "last.pt")["step"] == 2
    ref = losses(reference)
    assert sorted(losses(run)) == [1, 2]
    assert all(losses(run)[s] == pytest.approx(ref[s], rel=1e-5) for s in (1, 2))

    train_here(store, run)  # the rest in one process, without accumulation
    assert losses(run) == pytest.approx(ref, rel=1e-5)
    assert_same_weights(run, reference)
    assert (run / "policy").is_dir()


def test_fsdp_two_processes_match_one_and_resume_across_world_sizes(store, reference, tmp_path):
    run = tmp_path / "fsdp"
    torchrun(tmp_path, store, run, "fsdp", grad_accum=1, stop_after=2)
    train_here(store, run, stop_after=3)  # the sharded run's full checkpoint resumes in one process
    torchrun(tmp_path, store, run, "fsdp", grad_accum=1, stop_after=STEPS)  # and one process's in two
    assert losses(run) == pytest.approx(losses(reference), rel=1e-5)
    assert_same_weights(run, reference)
    # The exported policy is the full model, loadable in one process.
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.checkpoint import load_policy, read_demo_seeds

    assert load_policy(run / "policy").config.head.state_dropout == 0.5
    # with the seeds of its demonstrations, as a one-process training writes them (eval refuses those)
    assert read_demo_seeds(run / "policy") == read_demo_seeds(reference / "policy") == {
        "aloha/plate_top": {e.seed for e in DemoStore(store).episodes}}


def test_global_batch_must_split_over_ranks_and_micro_batches(tmp_path):
    from torchrl.objectives import LossModule

    class Quadratic(LossModule):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(3))

    ctx = DistributedContext(rank=0, world_size=3)  # checked before any process group is needed
    with pytest.raises(ValueError, match="batch_size=4 does not split into 3 ranks"):
        Trainer(Quadratic(), lambda g, n: None, config(), tmp_path, distributed=ctx)
    with pytest.raises(ValueError, match="split into 2 ranks x grad_accum=4"):
        Trainer(Quadratic(), lambda g, n: None, config(grad_accum=4), tmp_path, distributed=DistributedContext(world_size=2))
    with pytest.raises(Exception, match="grad_accum"):
        config(grad_accum=3)


def test_memory_estimate_shards_with_fsdp_only():
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.config import GeoAlignConfig

    paper = GeoAlignConfig.from_preset("paper")
    with torch.device("meta"):
        actor = make_policy(paper)
    ddp = estimate_memory(actor, world_size=2, strategy="ddp", micro_batch=8)
    fsdp = estimate_memory(actor, world_size=2, strategy="fsdp", micro_batch=8)
    n = sum(p.numel() for p in actor.parameters())
    assert ddp.params == 4 * n and fsdp.params == 2 * n and fsdp.optimizer == ddp.optimizer / 2
    assert "fsdp, world size 2" in str(fsdp)
    cpu = GeoAlignConfig.from_preset("cpu")
    assert policy_activation_bytes(paper, "bfloat16") > 100 * policy_activation_bytes(cpu, "bfloat16") > 0


def test_cli_runs_as_a_module_with_the_scale_out_flags():
    done = subprocess.run([sys.executable, "-m", "geoalign_rl.cli", "train", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--strategy" in done.stdout and "--grad-accum" in done.stdout and "torchrun" in done.stdout


@pytest.mark.parametrize("head_reads_images", [True, False])
def test_ddp_trains_a_policy_whose_semantic_encoder_reads_no_view(tmp_path, head_reads_images):
    """A head that reads no image (head_reads_images=False) leaves the semantic encoder's image tokenizer
    without a gradient; DDP's reducer then fails on the second step unless told (ddp_options)."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel
    from tensordict import TensorDict

    from geoalign_rl import keys
    from geoalign_rl.policy.actor import make_policy, tiny_config
    from geoalign_rl.policy.loss import FlowMatchingLoss
    from geoalign_rl.training.distributed import ddp_options

    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=3, pose_readout="keypoints",
                                    head_reads_images=head_reads_images))
    loss = FlowMatchingLoss(actor, generator=torch.Generator().manual_seed(0))
    assert ddp_options(loss) == {"static_graph": not head_reads_images}
    cfg = actor.config
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (4, 3, 28, 28), dtype=torch.uint8)
                     for c in cfg.camera_names}, [4])
    td[keys.STATE] = torch.randn(4, cfg.state_dim)
    td[keys.INSTRUCTION] = "pick"
    td[keys.ACTION_CHUNK] = torch.randn(4, cfg.horizon, cfg.action_dim)
    td[keys.ACTION_IS_PAD] = torch.zeros(4, cfg.horizon, dtype=torch.bool)
    td[keys.OBJECT_POSE] = torch.randn(4, 3)
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'group'}", rank=0, world_size=1)
    try:
        ddp = DistributedDataParallel(loss, **ddp_options(loss))
        for _ in range(3):  # the reducer's check of the previous step runs at the second
            out = ddp(td.clone())
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()  # as the trainer does
    finally:
        dist.destroy_process_group()
