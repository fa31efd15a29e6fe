"""``sosmarl render``: draw a scenario acted by a seeded random policy, or a trained one, to PNG or GIF.

A PNG holds the last frame (the first when ``--steps 0``); a GIF holds one
frame per state, the start state included, until ``--steps`` steps are taken
or the episode ends. With ``--checkpoint`` a trained policy (a policy file, a
run directory or a learner checkpoint) plays greedily and its groups are drawn
as the overlay of each frame. The playing and drawing is ``sosmarl.playback``'s,
the loading of a trained policy ``sosmarl.policy_files``'s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sosmarl.errors import UserError
from sosmarl.playback import DEFAULT_FPS, episode_env, random_policy, rollout_frames, trained_policy
from sosmarl.policy_files import load_policy
from sosmarl.preflight import check_output_file

DEFAULT_STEPS = 50
SUFFIXES = (".png", ".gif")


def add_parser(subparsers: argparse._SubParsersAction) -> str:
    parser = subparsers.add_parser(
        "render",
        help="draw a scenario acted by a random or a trained policy to a PNG or GIF",
        description="Draw a scenario acted by a seeded random policy, or a trained one (--checkpoint), to a PNG "
        "(the last frame) or a GIF (every state).",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scenario", metavar="NAME", help="registry name, e.g. close-2b4a-30 (see `sosmarl scenarios`)")
    source.add_argument("--map", metavar="FILE.txt", type=Path, help="ASCII map file (# wall . floor A agent B box G goal)")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE.png|FILE.gif", help="output image")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, metavar="N", help=f"steps to act (default {DEFAULT_STEPS})")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the map, the placements and the policy (default 0)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", dest="settings", help="override a scenario field (repeatable)"
    )
    parser.add_argument("--mode", choices=["close", "normal"], help="cooperation mode (default: the scenario's; close for maps)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS, metavar="F", help=f"GIF frames per second (default {DEFAULT_FPS:g})")
    parser.add_argument("--cell-size", type=int, default=None, metavar="PX", help="pixels per cell (default: adaptive)")
    parser.add_argument(
        "--checkpoint", type=Path, metavar="PATH",
        help="act with a trained policy (greedy) instead of the random one: a policy.safetensors file or a run directory",
    )
    parser.add_argument("--map-seed", type=int, default=None, metavar="S",
                        help="seed of the map when it must differ from --seed (a run's map_seed; default: --seed)")
    return "render"


def run(args: argparse.Namespace) -> int:
    from env_server.factory import resolve_scenario
    from env_server.render import save_gif, save_png
    from env_server.scenarios import apply_overrides

    out: Path = args.out
    if out.suffix.lower() not in SUFFIXES:
        raise UserError(f"--out must end in .png or .gif, got {str(out)!r}")
    if args.steps < 0:
        raise UserError(f"--steps must be >= 0, got {args.steps}")
    if args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}")
    if args.cell_size is not None and args.cell_size < 1:
        raise UserError(f"--cell-size must be >= 1, got {args.cell_size}")
    if not args.fps > 0:
        raise UserError(f"--fps must be positive, got {args.fps}")
    check_output_file(out, "--out")  # before the rollout, not after it
    scenario = resolve_scenario(args.scenario, ascii_map=args.map, mode=args.mode)
    scenario = apply_overrides(scenario, args.settings)
    map_seed = args.seed if args.map_seed is None else args.map_seed
    if args.checkpoint is not None:
        trained = load_policy(args.checkpoint)
        env = episode_env(scenario, map_seed, args.seed, trained.model_config)  # the observation it was trained on
        policy = trained_policy(trained, len(env.possible_agents))
    else:
        env = episode_env(scenario, map_seed, args.seed)
        policy = random_policy(len(env.possible_agents), args.seed)
    frames = rollout_frames(env, policy, args.steps, seed=args.seed, cell_size=args.cell_size)
    if out.suffix.lower() == ".gif":
        save_gif(frames, out, fps=args.fps)
        written = len(frames)
    else:
        save_png(frames[-1], out)
        written = 1
    print(f"wrote {out}: {scenario.name}, {len(frames) - 1} steps, {written} frame{'s' if written > 1 else ''}")
    return 0


