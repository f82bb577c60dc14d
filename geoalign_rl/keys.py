"""Every TensorDict key of the project, defined once.

The observation and action layout follows TorchRL's canonical VLA schema
(:mod:`torchrl.data.vla.schema`, which mirrors OpenX and LeRobot), so TorchRL's VLA transforms,
replay buffers and losses read this project's data without renaming::

    TensorDict(
        observation: {
            image: {<camera>: uint8 [*B, 3, H, W]},          # IMAGE / image_key(cam)
            depth: {<camera>: float32 [*B, H, W] metres},     # DEPTH / depth_key(cam), optional
            camera: {<camera>: {intrinsic: [3, 3], extrinsic: [4, 4]}},  # optional
            state: float32 [*B, state_dim],                   # STATE
        },
        language_instruction: NonTensorData(str),             # INSTRUCTION
        action: float32 [*B, action_dim],                     # ACTION (one env step)
        vla_action: {chunk: float32 [*B, H, action_dim]},     # ACTION_CHUNK (policy output)
        action_is_pad: bool [*B, H],                          # ACTION_IS_PAD (training mask)
        success, done, terminated, truncated: bool [*B, 1],
        reward: float32 [*B, 1],
        geoalign: {...}                                       # policy intermediates, below
    )

Keys are plain strings or tuples (TensorDict nested keys). Never retype them as literals elsewhere:
import them from here. The names of the actor's stages (its ``TensorDictSequential`` children, the
prefixes of its state dict) and of its optimizer parameter groups are defined here too.

Example:
    >>> image_key("base_camera")
    ('observation', 'image', 'base_camera')
    >>> ACTION_CHUNK
    ('vla_action', 'chunk')
    >>> STAGES
    ('preprocess', 'gep', 'aligner', 'semantic', 'pose', 'head', 'postprocess')
"""

from __future__ import annotations

from torchrl.data.vla.schema import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    IMAGE_KEY,
    INSTRUCTION_KEY,
    OBSERVATION_KEY,
    STATE_KEY,
)

__all__ = [
    "OBSERVATION",
    "IMAGE",
    "DEPTH",
    "CAMERA",
    "STATE",
    "INSTRUCTION",
    "ACTION",
    "ACTION_CHUNK",
    "ACTION_IS_PAD",
    "REWARD",
    "DONE",
    "TERMINATED",
    "TRUNCATED",
    "SUCCESS",
    "SEED",
    "WALL_CLOCK",
    "EPISODE",
    "STEP",
    "NEXT",
    "POLICY",
    "GEP_FEATURES",
    "GEO_GRID",
    "GEO_TOKENS",
    "GEO_ATTENTION",
    "VLM_TOKENS",
    "VLM_MASK",
    "INSTRUCTION_EMBEDDING",
    "FLOW_NOISE",
    "STATE_NORMALIZED",
    "ACTION_CHUNK_NORMALIZED",
    "OBJECT_POSE",
    "OBJECT_POSE_NORMALIZED",
    "HEAD_STATE",
    "POSE_KEYPOINTS",
    "LATENT_OBSERVATION",
    "LATENT_ACTION",
    "EPISODE_RETURN",
    "LOSS_NOISE",
    "LOSS_TIME",
    "LOSS_STATE_KEEP",
    "LOSS_MASK_MEAN",
    "LOSS_POSE_TEACHER",
    "LOSS_POSE_NOISE",
    "LOSS_KEYPOINT_MEAN",
    "PREPROCESS_STAGE",
    "GEP_STAGE",
    "ALIGNER_STAGE",
    "SEMANTIC_STAGE",
    "POSE_STAGE",
    "HEAD_STAGE",
    "POSTPROCESS_STAGE",
    "STAGES",
    "POLICY_PARAMS",
    "GEP_BACKBONE_PARAMS",
    "POSE_READOUT_PARAMS",
    "image_key",
    "depth_key",
    "intrinsic_key",
    "extrinsic_key",
]

# -- Observation (TorchRL canonical VLA keys) -------------------------------------------------
OBSERVATION = OBSERVATION_KEY  # "observation"
IMAGE = IMAGE_KEY  # ("observation", "image"): one uint8 [3, H, W] entry per camera
STATE = STATE_KEY  # ("observation", "state"): proprioception, layout documented per robot
INSTRUCTION = INSTRUCTION_KEY  # "language_instruction": NonTensorData str
DEPTH = (OBSERVATION, "depth")  # metric depth per camera, float32 [H, W] in metres
CAMERA = (OBSERVATION, "camera")  # per-camera calibration

# -- Action ----------------------------------------------------------------------------------
ACTION = ACTION_KEY  # "action": the action executed this env step
ACTION_CHUNK = ACTION_CHUNK_KEY  # ("vla_action", "chunk"): [H, action_dim] predicted chunk
ACTION_IS_PAD = ACTION_IS_PAD_KEY  # "action_is_pad": [H] True where a chunk step is padding

# -- Step outcome ----------------------------------------------------------------------------
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
SUCCESS = "success"  # bool [1]: the task's success condition holds at this step
SEED = "seed"  # int64 [1]: the seed the current episode was reset with
WALL_CLOCK = "wall_clock"  # float64 [1]: time.monotonic() when this step's observation was made (evaluation)
EPISODE = "episode"  # int64 []: index of the demonstration a stored frame belongs to (SliceSampler traj_key)
STEP = "step_count"  # int64 [1]: step index of a stored frame inside its demonstration
NEXT = "next"

# -- Policy intermediates (written by the actor's submodules) --------------------------------
POLICY = "geoalign"
GEP_FEATURES = (POLICY, "gep_features")  # [V, 96, h, w] stage-1 grid per view (before projection)
GEO_GRID = (POLICY, "geo_grid")  # Phi: [V * h * w, d_g] projected grid with pos/view embeddings
GEO_TOKENS = (POLICY, "geo_tokens")  # Z_geo: [K, d_v] compact geometry tokens
GEO_ATTENTION = (POLICY, "geo_attention")  # [heads, K, V, h, w] aligner attention weights
VLM_TOKENS = (POLICY, "vlm_tokens")  # Z_vlm: [L_v, d_v] semantic tokens
VLM_MASK = (POLICY, "vlm_mask")  # [L_v] bool, True where a semantic token is valid
INSTRUCTION_EMBEDDING = (POLICY, "instruction_embedding")  # [d_text] cached sentence embedding
FLOW_NOISE = (POLICY, "flow_noise")  # [H, action_dim] initial noise of the flow sampler
STATE_NORMALIZED = (POLICY, "state_normalized")  # [state_dim] state after the preprocessor
ACTION_CHUNK_NORMALIZED = (POLICY, "action_chunk_normalized")  # [H, action_dim] head output before the postprocessor
# The object-pose readout (GeoAlignConfig.object_pose_dim > 0): its training target, its prediction, and the
# head's state input it makes (the normalized state, then the predicted poses).
OBJECT_POSE = ("privileged", "object_pose")  # float32 [pose_dim]: a demonstration's task-object poses (training only)
OBJECT_POSE_NORMALIZED = (POLICY, "object_pose_normalized")  # [pose_dim] the readout's prediction, normalized
HEAD_STATE = (POLICY, "head_state")  # [state_dim + pose_dim] STATE_NORMALIZED, then the detached prediction
POSE_KEYPOINTS = (POLICY, "pose_keypoints")  # [V, K, 2] a keypoint readout's (x, y) in [-1, 1], per view and keypoint

# -- RL fine-tuning in the flow's noise space (geoalign_rl.finetune) ----------------------------
LATENT_OBSERVATION = "latent_observation"  # float32 [D]: the noise policy's input, pooled frozen-policy features
LATENT_ACTION = "latent_action"  # float32 [H * action_dim]: the flow's initial noise chosen by the noise policy
EPISODE_RETURN = "episode_reward"  # float32 [1]: running sum of the per-step rewards (TorchRL's RewardSum)
# Per-sample randomness of the flow-matching loss, drawn once for the global batch
# (FlowMatchingLoss.draw_sample_randomness) so that slicing it over ranks or micro-batches changes nothing.
LOSS_NOISE = (POLICY, "loss_noise")  # [H, action_dim] eps of x_tau = (1 - tau) eps + tau A
LOSS_TIME = (POLICY, "loss_time")  # [] flow time tau
LOSS_STATE_KEEP = (POLICY, "loss_state_keep")  # [] bool, False where state dropout zeroes the head's state token
LOSS_MASK_MEAN = (POLICY, "loss_mask_mean")  # [] unpadded loss entries per sample, averaged over the global batch
LOSS_POSE_TEACHER = (POLICY, "loss_pose_teacher")  # [] bool, True where the head reads the true poses (pose_teacher_prob)
LOSS_POSE_NOISE = (POLICY, "loss_pose_noise")  # [pose_dim] N(0, 1) draws, scaled by pose_teacher_noise there
LOSS_KEYPOINT_MEAN = (POLICY, "loss_keypoint_mean")  # [] supervised keypoints per sample, averaged over the global batch

# -- Actor stages (geoalign_rl.policy.actor.make_policy), in the order they run ------------------
PREPROCESS_STAGE = "preprocess"  # StateNormalizer: STATE -> STATE_NORMALIZED
GEP_STAGE = "gep"  # GEPEncoder: camera images (or cached GEP_FEATURES) -> GEP_FEATURES, GEO_GRID; not in rgb_only
ALIGNER_STAGE = "aligner"  # StateQueryAligner: GEO_GRID, STATE_NORMALIZED -> GEO_TOKENS, GEO_ATTENTION; not in rgb_only
SEMANTIC_STAGE = "semantic"  # SemanticEncoder: INSTRUCTION, camera images -> VLM_TOKENS, VLM_MASK
POSE_STAGE = "pose"  # ObjectPoseReadout (VLM_TOKENS, VLM_MASK) or KeypointPoseReadout (camera images), STATE_NORMALIZED
#                     -> OBJECT_POSE_NORMALIZED, HEAD_STATE (and POSE_KEYPOINTS from keypoints); optional
HEAD_STAGE = "head"  # FlowMatchingHead: -> ACTION_CHUNK_NORMALIZED
POSTPROCESS_STAGE = "postprocess"  # ActionCodec: ACTION_CHUNK_NORMALIZED, STATE -> ACTION_CHUNK
STAGES = (PREPROCESS_STAGE, GEP_STAGE, ALIGNER_STAGE, SEMANTIC_STAGE, POSE_STAGE, HEAD_STAGE, POSTPROCESS_STAGE)

# -- Optimizer parameter groups (GeoAlignActor.parameter_groups; rates from TrainConfig) ---------
POLICY_PARAMS = "policy"  # every trainable parameter but the GEP backbone's: at TrainConfig.lr
GEP_BACKBONE_PARAMS = "gep_backbone"  # the unfrozen GEP backbone (unfrozen_encoder): at lr * encoder_lr_scale
POSE_READOUT_PARAMS = "pose_readout"  # the keypoint object-pose readout (pose_readout="keypoints"): at lr * pose_readout_lr_scale


def image_key(camera: str) -> tuple[str, ...]:
    """Key of camera ``camera``'s RGB image, uint8 ``[3, H, W]``."""
    return (*IMAGE, camera)


def depth_key(camera: str) -> tuple[str, ...]:
    """Key of camera ``camera``'s metric depth, float32 ``[H, W]`` in metres."""
    return (*DEPTH, camera)


def intrinsic_key(camera: str) -> tuple[str, ...]:
    """Key of camera ``camera``'s OpenCV intrinsic matrix, float32 ``[3, 3]``."""
    return (*CAMERA, camera, "intrinsic")


def extrinsic_key(camera: str) -> tuple[str, ...]:
    """Key of camera ``camera``'s OpenCV world-to-camera extrinsic, float32 ``[4, 4]``."""
    return (*CAMERA, camera, "extrinsic")
