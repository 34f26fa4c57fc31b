"""Export a trained actor for on-robot inference: an ONNX model and its JSON sidecar.

    python recipes/export_policy.py --checkpoint checkpoints/g1_stand_cpu.pt --out policy.onnx [--k 32]

Writes ``policy.onnx`` (inputs ``proprio`` (B, 96), ``height_map`` (B, 33, 21, 3); outputs ``action``,
``joint_target_offset`` (B, 29)) and ``policy.json`` (layout, joints, default pose, action scale, PD
gains, control rate, map geometry, encoder / K, measured parity). ``glad_rl.deploy.PolicyRunner`` runs
the pair on a robot. Either file existing already is refused unless ``--force``; an export that fails
leaves neither.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, error
from glad_rl.outputs import FORCE_HELP, refuse_existing

PROG = "glad-export"
RECIPE = "recipes/export_policy.py"


def parse_args(argv: list[str] | None = None, prog: str = PROG) -> argparse.Namespace:
    p = OneLineErrorParser(prog=prog, description=__doc__.splitlines()[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a PPO checkpoint (recipes/ppo_glad.py writes them)")
    p.add_argument("--out", default="policy.onnx",
                   help="ONNX file to write; the sidecar gets the .json suffix")
    p.add_argument("--k", type=int, default=None,
                   help="inference-time K for GLAD-family encoders with top-K (default: the trained K)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    if Path(args.out).suffix != ".onnx":
        p.error(f"--out must end in .onnx, got {args.out!r}")
    return args


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    args = parse_args(argv, prog)
    outputs = [Path(args.out), Path(args.out).with_suffix(".json")]  # glad_rl.deploy.sidecar_path
    try:
        refuse_existing("--out", args.out, outputs, args.force)
        from glad_rl.deploy import export_policy

        before = {p: _stamp(p) for p in outputs}
        try:
            result = export_policy(args.checkpoint, args.out, k=args.k)
        except BaseException:
            for p in outputs:  # what a failed export wrote is this command's, not the user's: removed
                if _stamp(p) != before[p]:
                    p.unlink(missing_ok=True)
            raise
    except (ValueError, FileNotFoundError) as err:
        return error(prog, str(err))
    meta = result.metadata
    print(f"wrote {result.onnx_path} and {result.sidecar_path}: encoder {meta['encoder']}, K={meta['k']}, "
          f"max |onnxruntime - torch| = {meta['parity']['max_abs_diff']:.2e} on {meta['parity']['samples']} "
          "random observations")
    return 0


def _stamp(path: Path) -> tuple[int, int] | None:
    """(size, mtime in ns) of ``path``, None when it does not exist."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_size, st.st_mtime_ns


if __name__ == "__main__":
    sys.exit(main())
