"""Export a trained actor for on-robot inference: an ONNX model and its JSON sidecar.

    python recipes/export_policy.py --checkpoint runs/glad_s2/checkpoints/last.pt --out policy.onnx [--k 32]

Writes ``policy.onnx`` (inputs ``proprio`` (B, 96), ``height_map`` (B, 33, 21, 3); outputs ``action``,
``joint_target_offset`` (B, 29)) and ``policy.json`` (layout, joints, default pose, action scale, PD
gains, control rate, map geometry, encoder / K, measured parity). ``glad_rl.deploy.PolicyRunner`` runs
the pair on a robot.
"""

from __future__ import annotations

import argparse
import sys

from glad_rl.deploy import export_policy


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="a PPO checkpoint (recipes/ppo_glad.py writes them)")
    p.add_argument("--out", default="policy.onnx",
                   help="ONNX file to write; the sidecar gets the .json suffix")
    p.add_argument("--k", type=int, default=None,
                   help="inference-time K for GLAD-family encoders with top-K (default: the trained K)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        result = export_policy(args.checkpoint, args.out, k=args.k)
    except (ValueError, FileNotFoundError) as err:
        print(f"export_policy: {err}", file=sys.stderr)
        return 2
    meta = result.metadata
    print(f"wrote {result.onnx_path} and {result.sidecar_path}: encoder {meta['encoder']}, K={meta['k']}, "
          f"max |onnxruntime - torch| = {meta['parity']['max_abs_diff']:.2e} on {meta['parity']['samples']} "
          "random observations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
