"""``rvio2 simulate --out DIR [--trajectory NAME|FILE.tum] [--duration S] [--seed N]
[--effect NAME=VALUE[,VALUE...]]...`` (CONVENTIONS §6)."""
from __future__ import annotations

import argparse
from pathlib import Path

from factors.effects import EFFECT_NAMES, get_effect

from ..sim.simulate import SimConfig, simulate, write_simulation
from ..sim.trajectory import MOTIONS


def parse_effect(text: str) -> tuple[str, list[float]]:
    """``NAME=V1,V2,...`` to ``(NAME, [V1, V2, ...])``; ValueError naming the problem."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not values.strip():
        raise ValueError(f"--effect {text!r}: expected NAME=VALUE[,VALUE...]")
    effect = get_effect(name)
    try:
        parsed = [float(v) for v in values.split(",")]
    except ValueError:
        raise ValueError(f"--effect {text!r}: values must be numbers") from None
    if len(parsed) != effect.dim:
        raise ValueError(f"--effect {text!r}: {name} takes {effect.dim} value(s) ({', '.join(effect.params)})")
    return name, parsed


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a data set with hidden physical effects",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="output data set folder")
    p.add_argument("--trajectory", default="handheld",
                   help=f"one of {', '.join(MOTIONS)}, or a TUM trajectory file (default handheld)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds, rest included (default 60)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE[,VALUE...]",
                   help=f"hide an effect: {', '.join(EFFECT_NAMES)}")
    p.add_argument("--features", type=int, default=150, help="tracked features per image (default 150)")
    p.add_argument("--pixel-noise", type=float, default=1.0, help="σ of each pixel coordinate [px]")
    p.add_argument("--distortion", default="radial-tangential", choices=["radial-tangential", "equidistant"])


def run(args) -> int:
    effects = dict(parse_effect(e) for e in args.effect)
    if args.duration <= 3.0:
        raise ValueError(f"--duration {args.duration}: must exceed the 2.5 s rest and ramp")
    config = SimConfig(trajectory=args.trajectory, duration=args.duration, seed=args.seed, effects=effects,
                       features=args.features, pixel_noise=args.pixel_noise,
                       distortion_model=args.distortion, progress=True)
    sim = simulate(config)
    write_simulation(sim, args.out)
    ds = sim.dataset
    print(f"wrote {args.out}: {len(ds.imu)} IMU samples, {len(ds.images)} images, {len(ds.tracks)} "
          f"observations of {len(set(ds.tracks.feature_id.tolist()))} tracks; hidden: "
          f"{', '.join(f'{k}={v}' for k, v in effects.items()) or 'none'}")
    return 0
