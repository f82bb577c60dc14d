"""Does each object stay in view? The share of resets whose object centres project inside each camera.

Before a zoom (``--camera-zoom cam_high=2``, rung 3) is chosen for a task, check that it keeps the task's
objects in the zoomed view: an object outside a view cannot be read there, and a keypoint readout's spatial
softmax only reaches the centres of its map's first to last cells (``KeypointPoseReadout.keypoint_coordinates``,
the last 3.5 px of a 112 px view are out of its reach). For every reset seed this projects each oracle body's
true centre (the oracle env's pose entries) into each served camera with the frame's calibration, and counts
where it lies: in front of the camera and within the readout's reach. Prints a table per camera and object,
and the worst seeds; nothing is trained. Use seeds no test uses (default 10000+, the ladder's start frames).

    .venv/bin/python benchmarks/view_coverage.py --task aloha/transparent_bottle --camera-zoom cam_high=2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import geoalign_rl  # noqa: F401  (MUJOCO_GL before torchrl)
import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.models.keypoint_pose_readout import KeypointPoseReadout


def project(centres: torch.Tensor, intrinsic: torch.Tensor, extrinsic: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``centres [O, 3]`` world points -> ``(uv [O, 2]`` OpenCV pixels, ``z [O]`` depths) in one camera.

    >>> K = torch.tensor([[100.0, 0, 56], [0, 100.0, 56], [0, 0, 1]])
    >>> uv, z = project(torch.tensor([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0]]), K, torch.eye(4))
    >>> uv.tolist(), z.tolist()
    ([[56.0, 56.0], [61.0, 46.0]], [1.0, 2.0])
    """
    p = centres @ extrinsic[:3, :3].T + extrinsic[:3, 3]  # [O, 3] camera frame (OpenCV: z forward)
    z = p[:, 2]
    uv = (p @ intrinsic.T)[:, :2] / z.clamp_min(1e-6)[:, None]
    return uv, z


def in_reach(uv: torch.Tensor, z: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """``[O]`` bools: in front of the camera and within a keypoint readout's reach in an ``image_size`` view.

    >>> in_reach(torch.tensor([[56.0, 56.0], [110.0, 56.0], [56.0, 56.0]]), torch.tensor([1.0, 1.0, -1.0]), (112, 112))
    tensor([ True, False, False])
    """
    xy = KeypointPoseReadout.keypoint_coordinates(uv, image_size)
    return (z > 0) & (xy.abs() <= 1).all(-1)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True, help="an oracle-capable task, e.g. aloha/plate_top")
    parser.add_argument("--cameras", nargs="+", default=["cam_high", "cam_right_wrist"])
    parser.add_argument("--camera-zoom", nargs="*", default=[], metavar="CAMERA=FACTOR")
    parser.add_argument("--image-size", type=int, default=112)
    parser.add_argument("--resets", type=int, default=200)
    parser.add_argument("--seed", type=int, default=10000, help="first reset seed")
    parser.add_argument("--out", type=Path, help="write the table as JSON here")
    args = parser.parse_args(argv)
    if args.resets < 1:
        raise SystemExit(f"--resets {args.resets}: expected at least 1")
    torch.set_num_threads(1)
    from geoalign_rl.cli.demos import parse_camera_zoom
    from geoalign_rl.config import ConfigError
    from geoalign_rl.envs.aloha import pose_bodies
    from geoalign_rl.tasks import make_env

    try:
        zoom = parse_camera_zoom(args.camera_zoom)
    except ConfigError as err:
        raise SystemExit(str(err)) from None
    env = make_env(args.task, cameras=tuple(args.cameras), image_size=args.image_size,
                   camera_zoom=zoom, depth=False, oracle=True)
    try:
        layout = list(env.state_layout)
        bodies = pose_bodies(layout)  # {name: offset of its x}
        if not bodies:
            raise SystemExit(f"{args.task}: its oracle state names no object poses ({layout[-3:]}...)")
        size = tuple(env.image_size)
        seen = {cam: {name: 0 for name in bodies} for cam in env.camera_names}
        worst: list[tuple[int, str, str]] = []
        for seed in range(args.seed, args.seed + args.resets):
            td = env.reset(TensorDict({keys.SEED: torch.tensor([seed])}, []))
            state = td.get(keys.STATE).float()
            centres = torch.stack([state[o:o + 3] for o in bodies.values()])  # [O, 3] world
            for cam in env.camera_names:
                uv, z = project(centres, td.get(keys.intrinsic_key(cam)).float(), td.get(keys.extrinsic_key(cam)).float())
                for name, ok in zip(bodies, in_reach(uv, z, size).tolist()):
                    seen[cam][name] += ok
                    if not ok:
                        worst.append((seed, cam, name))
    finally:
        env.close()
    table = {cam: {name: n / args.resets for name, n in per.items()} for cam, per in seen.items()}
    shown = ", ".join(args.camera_zoom) or "none"
    print(f"{args.task}, zoom {shown}, {args.resets} resets from seed {args.seed}: share in view (within the readout's reach)")
    print("| camera | " + " | ".join(bodies) + " |")
    print("| --- |" + " ---: |" * len(bodies))
    for cam, per in table.items():
        print(f"| {cam} | " + " | ".join(f"{100 * v:.1f}%" for v in per.values()) + " |")
    # the exceptions: seeds out of view where the object is mostly in view (a wrist camera at reset sees none)
    exceptions = [(s, c, n) for s, c, n in worst if table[c][n] >= 0.5]
    if exceptions:
        print("out of a view that mostly holds it, first 10:",
              ", ".join(f"seed {s} {c} {n}" for s, c, n in exceptions[:10]))
    result = {"task": args.task, "camera_zoom": args.camera_zoom, "resets": args.resets, "seed": args.seed,
              "in_view": table, "out_of_view": [list(w) for w in worst]}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(result, indent=1))
        tmp.replace(args.out)
    return result


if __name__ == "__main__":
    sys.exit(main() and 0)
