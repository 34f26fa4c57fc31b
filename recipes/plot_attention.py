"""Attention pictures like the paper's Fig. 7: global (yellow) and local (red) weights on several terrains.

    python recipes/plot_attention.py --checkpoint runs/glad/checkpoints/last.pt --out runs/attention.png
    python recipes/plot_attention.py --encoder glad --out /tmp/attention.png   # fresh encoder (smoke test)

For every terrain of ``--terrains`` the policy walks ``--steps`` policy steps from a reset; the last
observation's map, global weights, local MHA weights (heads averaged) and feet are drawn, one panel per
terrain (training-layout tiles: one panel per terrain type at ``--level``), in the picture file ``--out``
(an existing one is refused unless ``--force``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, one_line_errors, quiet_warp
from glad_rl.outputs import FORCE_HELP, refuse_existing

PROG = "plot_attention.py"
PICTURE_SUFFIXES = (".png", ".pdf", ".svg")
COURSE_TITLES = {"a": "course a: stones, double -> single row", "b": "course b: single row, offsets",
                 "c": "course c: random pillars", "d": "course d: sinusoidal pillars"}


def parse_args(argv=None) -> argparse.Namespace:
    p = OneLineErrorParser(prog=PROG, description=__doc__.split("\n\n")[0],
                           formatter_class=DefaultsHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="PPO checkpoint (.pt)")
    src.add_argument("--encoder", help="a freshly initialised encoder of this name instead of a checkpoint")
    p.add_argument("--k", type=int, default=None, help="K at inference for GLAD-family encoders")
    p.add_argument("--terrains", default="flat,layout,a,b,c,d",
                   help="comma-separated: flat, layout (every tile type of --stage), a, b, c, d")
    p.add_argument("--stage", type=int, default=2, choices=(1, 2), help="training layout of this stage")
    p.add_argument("--level", type=int, default=9, help="curriculum level of the layout tiles (0-9)")
    p.add_argument("--steps", type=int, default=50, help="policy steps before the snapshot")
    p.add_argument("--seed", type=int, default=0, help="seed of the env's draws and of a fresh encoder")
    p.add_argument("--backend", default="cpu", choices=("cpu", "warp"),
                   help="physics: cpu (MuJoCo C on threads) or warp (MuJoCo-Warp)")
    p.add_argument("--device", default="cpu", help="torch device: cpu, cuda or cuda:N")
    p.add_argument("--columns", type=int, default=4, help="panels per row of the picture")
    p.add_argument("--out", default="attention.png",
                   help=f"the picture file, {', '.join(PICTURE_SUFFIXES)}; its directory is created")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    if Path(args.out).suffix.lower() not in PICTURE_SUFFIXES or Path(args.out).is_dir():
        p.error(f"--out names the picture file, ending in one of {', '.join(PICTURE_SUFFIXES)}; "
                f"got {args.out!r}")
    with one_line_errors(PROG):
        refuse_existing("--out", args.out, [args.out], args.force)
    args.terrains = [t.strip() for t in args.terrains.split(",") if t.strip()]
    bad = [t for t in args.terrains if t not in ("flat", "layout", *COURSE_TITLES)]
    if bad:
        p.error(f"unknown terrain(s) {bad}; choose from flat, layout, a, b, c, d")
    return args


def load_module(args):
    """(policy module, probe, label, env config) from the checkpoint (the env config it was trained in, at
    ``--stage``) or a fresh encoder (None: the default env)."""
    from glad_rl.eval.attention_probe import AttentionProbe

    if args.checkpoint:
        from glad_rl.envs.config import with_stage
        from glad_rl.training.checkpoint import load_checkpoint
        from glad_rl.training.trained_policy import checkpoint_env_config, load_policy

        state = load_checkpoint(args.checkpoint)
        label, env_cfg = state["encoder"], with_stage(checkpoint_env_config(state), args.stage)
        module = load_policy(args.checkpoint, device=args.device)
    else:
        from glad_rl.training.build import g1_actor_critic

        module, _ = g1_actor_critic(args.encoder, seed=args.seed, device=args.device)
        label, env_cfg = f"{args.encoder} (untrained)", None
    probe = AttentionProbe(module)
    if args.k is not None:
        probe.encoder.k = args.k
    return module.eval(), probe, label, env_cfg


def main(argv=None) -> str:
    args = parse_args(argv)
    if args.backend == "warp":
        quiet_warp(args.device)
    try:
        module, probe, label, env_cfg = load_module(args)
    except (FileNotFoundError, ValueError) as err:  # a missing or foreign checkpoint, a bad --k or --encoder
        fail(PROG, str(err))
    import torch

    from glad_rl.envs import make_env
    from glad_rl.envs.terrain.generators import STAGE_TYPES
    from glad_rl.eval.plots import collect_panels, plot_attention

    panels = []
    for terrain in args.terrains:
        common = dict(backend=args.backend, device=args.device, seed=args.seed,
                      **({"stage": args.stage} if env_cfg is None else {"config": env_cfg}))
        if terrain == "layout":
            types = tuple(STAGE_TYPES[args.stage])
            env = make_env(num_envs=len(types), terrain=None, layout_types=types, **common)
            level = torch.full((len(types),), args.level, dtype=torch.long, device=env.device)
            env.reset = _reset_at_level(env, level)
            titles = [f"{t} (level {args.level})" for t in types]
        else:
            course = {"course_seed": args.seed, "course_instances": 1} if terrain != "flat" else {}
            env = make_env(num_envs=1, terrain=terrain, **course, **common)
            titles = ["flat ground" if terrain == "flat" else COURSE_TITLES[terrain]]
        panels += collect_panels(module, probe, env, titles, args.steps, label=label)
        env.close()
    path = plot_attention(panels, args.out, columns=args.columns)
    print(f"wrote {path}")
    return str(path)


def _reset_at_level(env, level):
    """env.reset that puts every robot on tiles of curriculum ``level`` (the env reads ``terrain_level``)."""
    from tensordict import TensorDict

    reset = env.reset

    def at_level(td=None, **kw):
        return reset(TensorDict({"terrain_level": level}, batch_size=env.batch_size, device=env.device), **kw)
    return at_level


if __name__ == "__main__":
    main()
