"""RL fine-tuning of a trained GeoAlign policy in its flow's noise space (DSRL) with TorchRL.

* :class:`~geoalign_rl.finetune.config.FinetuneConfig`: the run's settings (presets ``paper``, ``cpu``, ``tiny``).
* :func:`~geoalign_rl.finetune.noise_env.make_noise_env`: the task env as a noise-space env.
* :mod:`~geoalign_rl.finetune.latent_policy`: the frozen base, the TanhNormal noise policy and its critics,
  :class:`~geoalign_rl.finetune.latent_policy.FinetunedActor`.
* :class:`~geoalign_rl.finetune.dsrl.DSRLTrainer`: the resumable SAC / PPO loop;
  :func:`~geoalign_rl.finetune.dsrl.load_finetuned_policy` loads its result for evaluation.
"""

from geoalign_rl.finetune.config import FinetuneConfig
from geoalign_rl.finetune.latent_policy import FinetunedActor, FrozenBase, make_latent_actor, make_qvalue, make_value
from geoalign_rl.finetune.noise_env import make_noise_env

__all__ = ["FinetuneConfig", "FinetunedActor", "FrozenBase", "make_latent_actor", "make_qvalue", "make_value",
           "make_noise_env", "DSRLTrainer", "load_finetuned_policy"]


def __getattr__(name):
    if name in ("DSRLTrainer", "load_finetuned_policy"):
        from geoalign_rl.finetune import dsrl

        return getattr(dsrl, name)
    raise AttributeError(f"module 'geoalign_rl.finetune' has no attribute {name!r}")
