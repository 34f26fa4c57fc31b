"""Watch a policy walk (or stand), steer and push it, and see what its terrain encoder attends to.

    python recipes/play.py --checkpoint checkpoints/g1_stand_cpu.pt        # a window, or a browser page
    python recipes/play.py --checkpoint CKPT --terrain layout --level 3 --type stairs_up --viewer browser
    python recipes/play.py --agent zero --terrain a --speed 0.5             # no checkpoint needed

One robot on the CPU backend, in the env config the checkpoint was trained in, stepped in real time
(``--speed`` slower or faster) with the policy's mean action. ``--viewer native`` opens MuJoCo's window,
``--viewer browser`` serves a page (Viser) at http://HOST:PORT (``--port 0``: a free port), and ``auto``
takes the window where a display works and the page otherwise. The page has play / pause / step / reset,
the velocity command, the terrain and level, pushes, plots of the command against the measured velocity
and of the reward terms, and the attention layers: the 33 x 21 map points, the global attention on the map
cells, the K local features kept with their MHA weights, and each foot's latest touchdown with the
attention-foothold metrics of the evaluation. Ctrl-C stops (exit status 130); closing the page does not.
"""

from __future__ import annotations

import signal
import sys

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, importable

PROG = "glad-play"
RECIPE = "recipes/play.py"
AGENTS = ("policy", "zero", "random")
VIEWERS = ("auto", "native", "browser")
TERRAIN_CHOICES = ("flat", "layout", "a", "b", "c", "d")  # glad_rl.viewer.session.TERRAINS, torch-free


def _parser(prog: str) -> OneLineErrorParser:
    from glad_rl.commands import describe

    p = OneLineErrorParser(prog=prog, description=describe(__doc__, RECIPE, prog),
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="PPO checkpoint (.pt); needed by --agent policy")
    p.add_argument("--agent", choices=AGENTS, default="policy",
                   help="the checkpoint's policy, zero actions, or uniform random actions")
    p.add_argument("--terrain", choices=TERRAIN_CHOICES, default="flat",
                   help="flat ground, the stage's training layout, or a test course")
    p.add_argument("--level", type=int, default=0, help="curriculum level of the layout tile (0 = easiest)")
    p.add_argument("--type", default=None, help="terrain type of the layout tile (default: the first)")
    p.add_argument("--stage", type=int, choices=(1, 2), default=None,
                   help="env randomisation of this training stage (default: the checkpoint's, else 1)")
    p.add_argument("--preset", default="paper", help="env preset without a checkpoint (paper, walk, stand)")
    p.add_argument("--command", type=float, nargs=3, metavar=("VX", "VY", "YAW_RATE"), default=None,
                   help="hold this command (m/s, m/s, rad/s); default: the env's own commands")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall-clock second")
    p.add_argument("--viewer", choices=VIEWERS, default="auto",
                   help="MuJoCo's window, a browser page, or the window where a display works")
    p.add_argument("--host", default="127.0.0.1", help="address the page is served on (0.0.0.0: every one)")
    p.add_argument("--port", type=int, default=8080, help="port of the page (0: a free one)")
    p.add_argument("--seed", type=int, default=0, help="seed of the env and the random agent")
    p.add_argument("--steps", type=int, default=0, help="stop after this many policy steps (0: run until "
                                                        "Ctrl-C or the window closes)")
    return p


class _Stop(Exception):
    """SIGTERM, turned into an exception on the main thread as Ctrl-C is."""


def _raise_stop(signum, frame):
    raise _Stop


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    p = _parser(prog)
    a = p.parse_args(argv)
    if not a.speed > 0:
        p.error(f"argument --speed: must be > 0, got {a.speed}")
    for flag in ("level", "steps", "port"):
        if getattr(a, flag) < 0:
            p.error(f"argument --{flag}: must be >= 0, got {getattr(a, flag)}")
    if a.agent == "policy" and a.checkpoint is None:
        p.error("--agent policy needs --checkpoint (or use --agent zero / random)")
    previous = signal.signal(signal.SIGTERM, _raise_stop)
    try:
        return _play(prog, a, _choose_viewer(prog, a))
    except (KeyboardInterrupt, _Stop) as stop:
        print(f"{prog}: stopped by {'Ctrl-C' if isinstance(stop, KeyboardInterrupt) else 'SIGTERM'}",
              flush=True)
        return 128 + (signal.SIGINT if isinstance(stop, KeyboardInterrupt) else signal.SIGTERM)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _choose_viewer(prog: str, a) -> str:
    """'native' or 'browser' for ``a.viewer``, after the checks that refuse it in one line."""
    if a.viewer in ("auto", "native"):
        from glad_rl.viewer.native import display_failure

        failure = display_failure()
        if failure is None:
            return "native"
        if a.viewer == "native":
            fail(prog, f"--viewer native: {failure}")
    if not importable("viser"):
        fail(prog, "--viewer browser needs viser: pip install -e '.[viewer]'")
    from glad_rl.viewer.browser import check_port

    try:
        check_port(a.host, a.port)
    except OSError as err:
        fail(prog, f"--port: {err}; pick another (--port 0 takes a free one)")
    return "browser"


def _play(prog: str, a, viewer_kind: str) -> int:
    import torch

    from glad_rl.envs.config import make_config, with_stage
    from glad_rl.eval.attention_probe import AttentionProbe
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy
    from glad_rl.viewer.loop import Controls, run_loop
    from glad_rl.viewer.session import PlaySession, layout_types, random_agent, zero_agent

    torch.set_num_threads(1)  # one robot: torch's threads would only compete with MuJoCo's
    if a.checkpoint is not None:
        try:
            cfg = checkpoint_env_config(a.checkpoint)
            policy = load_policy(a.checkpoint) if a.agent == "policy" else None
        except (FileNotFoundError, ValueError, KeyError, RuntimeError) as err:
            fail(prog, f"--checkpoint: {err}".splitlines()[0])
        cfg = with_stage(cfg, cfg.stage if a.stage is None else a.stage)
    else:
        try:
            cfg = make_config(a.stage or 1, a.preset)
        except ValueError as err:
            fail(prog, f"--preset: {err}")
        policy = None
    types = layout_types(cfg)
    if a.type is not None and a.type not in types:
        fail(prog, f"--type {a.type!r} is not a tile type of the stage-{cfg.stage} layout; choose from "
                   f"{sorted(set(types))}")
    if a.level >= cfg.num_levels:
        fail(prog, f"--level {a.level}: the layout has levels 0..{cfg.num_levels - 1}")
    agent = {"policy": policy, "zero": zero_agent, "random": random_agent(a.seed)}[a.agent]
    probe = AttentionProbe(policy) if policy is not None else None
    tile = types.index(a.type) if a.type is not None else 0
    try:
        session = PlaySession(cfg, agent, probe, a.terrain, a.level if a.terrain == "layout" else 0, tile,
                              seed=a.seed)
    except ValueError as err:
        fail(prog, str(err))
    try:
        if a.command is not None:
            session.hold_command(tuple(a.command))
        controls = Controls(speed=a.speed)
        if viewer_kind == "native":
            from glad_rl.viewer.native import NativeViewer

            viewer = NativeViewer(session, controls)
            print(f"{prog}: MuJoCo window open (space pauses; close it or Ctrl-C to stop)", flush=True)
        else:
            from glad_rl.viewer.browser import BrowserViewer

            viewer = BrowserViewer(session, controls, a.host, a.port, types)
            if a.port and viewer.server.get_port() != a.port:  # taken between the check and the start
                viewer.close()
                fail(prog, f"--port: port {a.port} on {a.host} is in use; pick another (--port 0 takes a "
                           "free one)")
            print(f"{prog}: serving {viewer.url} (open it in a browser; Ctrl-C stops)", flush=True)
        try:
            steps = run_loop(session, viewer, controls, max_steps=a.steps or None)
        finally:
            viewer.close()
        print(f"{prog}: {steps} policy steps, {session.episode} episodes", flush=True)
        return 0
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
