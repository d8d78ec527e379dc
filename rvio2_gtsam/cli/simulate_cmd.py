"""``rvio2 simulate --out DIR [--trajectory NAME|FILE.tum] [--duration S] [--seed N]
[--effect NAME=VALUE[,VALUE...]]... [--effect-walk NAME=DENSITY]... [--sensor NAME]... [--images ...]``
(CONVENTIONS §6).

Without ``--images`` the camera data are feature tracks (cam0/tracks.csv) of landmarks in a room. With
``--images`` the camera data are PNG images of a textured room (cam0/data/*.png), rendered with the true
calibration (rolling shutter row by row, time offset, distortion, intrinsics) and no tracks file: `rvio2
run`/`diagnose` then track them with the front end, as on a real recording. ``--sensor`` adds a plugin
sensor besides IMU and camera (``baro0``: an altimeter; ``leica0``: a position sensor; docs/adding_a_sensor.md).
``--effect-walk NAME=DENSITY`` makes an effect drift: a random walk of that density [unit/√s] on top of its
``--effect`` value (e.g. an altimeter bias drifting with the weather)."""
from __future__ import annotations

from ..errors import UsageError


from factors.effects import get_effect

from ..sim.render import RenderParams
from ..sim.simulate import SimConfig, simulate, write_simulation
from ..sim.trajectory import MOTIONS
from ..sensors import AIDING_SENSORS
from .help import HelpFormatter, effects_help, plain
from .options import add_out_argument, count, nonnegative, number, positive, seed


def parse_effect(text: str) -> tuple[str, list[float]]:
    """``NAME=V1,V2,...`` to ``(NAME, [V1, V2, ...])``; ValueError naming the problem."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not values.strip():
        raise UsageError(f"--effect {text!r}: expected NAME=VALUE[,VALUE...]")
    effect = get_effect(name)
    try:
        parsed = [float(v) for v in values.split(",")]
    except ValueError:
        raise UsageError(f"--effect {text!r}: values must be numbers") from None
    if len(parsed) != effect.dim:
        raise UsageError(f"--effect {text!r}: {name} takes {effect.dim} value(s) ({', '.join(effect.params)})")
    return name, parsed


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a data set with hidden physical effects",
                       description=plain(__doc__), epilog=effects_help(), formatter_class=HelpFormatter)
    add_out_argument(p, "output data set folder")
    p.add_argument("--trajectory", default="handheld",
                   help=f"one of {', '.join(MOTIONS)}, or a TUM trajectory file (default handheld)")
    p.add_argument("--duration", type=number(float, 3.0, low_open=True, what="[s]"), default=60.0,
                   help="seconds, the 2.5 s of rest and ramp included (default 60)")
    p.add_argument("--seed", type=seed, default=0, help="random seed of the simulation")
    p.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE[,VALUE...]",
                   help="hide an effect (repeatable; NAME and value counts below)")
    p.add_argument("--effect-walk", action="append", default=[], metavar="NAME=DENSITY",
                   help="make an effect drift: a random walk of DENSITY [its unit/√s] from its --effect value "
                        "(repeatable; the simulator drifts time_offset and the effects of the --sensor plugins that "
                        "declare it, e.g. altimeter_bias)")
    p.add_argument("--effect-drift", action="append", default=[], metavar="NAME=RATE",
                   help="make an effect drift linearly: RATE [its unit/s] from its --effect value (a camera clock "
                        "running 200 ppm fast: time_offset=2e-4; repeatable)")
    p.add_argument("--sensor", action="append", default=[], metavar="NAME",
                   help="simulate a plugin sensor besides IMU and camera, by folder or name: "
                        + ", ".join(f"{s.folder} ({s.name})" for s in AIDING_SENSORS) + "; repeatable")
    p.add_argument("--features", type=count, default=150, help="tracked features per image (default 150)")
    p.add_argument("--pixel-noise", type=positive, default=1.0, metavar="PX",
                   help="σ of each pixel coordinate [px] (default 1)")
    p.add_argument("--distortion", default="radial-tangential", choices=["radial-tangential", "equidistant"],
                   help="the lens model of the simulated camera and of its cam0/sensor.yaml (default radial-tangential)")
    g = p.add_argument_group("images (--images)")
    g.add_argument("--images", action="store_true",
                   help="render PNG images of a textured room instead of writing feature tracks")
    g.add_argument("--image-scale", type=positive, default=1.0,
                   help="resolution and intrinsics × this (default 1: 752×480)")
    g.add_argument("--exposure", type=nonnegative, default=0.0, metavar="S",
                   help="exposure time for motion blur [s] (default 0: no blur)")
    g.add_argument("--image-noise", type=nonnegative, default=1.0, metavar="GREY",
                   help="σ of the sensor noise [grey levels of 255] (default 1)")
    g.add_argument("--gain-jitter", type=nonnegative, default=0.0, metavar="SIGMA",
                   help="σ of a per-image exposure gain, relative (default 0)")
    g.add_argument("--supersample", type=count, default=2, metavar="N",
                   help="N×N rays per pixel (anti-aliasing; default 2)")


def parse_walk(text: str, option: str = "--effect-walk", what: str = "DENSITY", unit: str = "/√s",
               negative: bool = False) -> tuple[str, float]:
    """``NAME=NUMBER`` to ``(NAME, NUMBER)``; ValueError naming the problem (``negative``: allowed)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep:
        raise UsageError(f"{option} {text!r}: expected NAME={what}")
    effect = get_effect(name)
    try:
        number = float(value)
    except ValueError:
        raise UsageError(f"{option} {text!r}: the {what.lower()} must be a number [{effect.units}{unit}]") from None
    if not (abs(number) < float("inf")) or (not negative and number < 0):
        raise UsageError(f"{option} {text!r}: the {what.lower()} must be finite{'' if negative else ' and ≥ 0'}")
    return name, number


def run(args) -> int:
    effects = dict(parse_effect(e) for e in args.effect)
    walks = dict(parse_walk(w) for w in args.effect_walk)
    drifts = dict(parse_walk(d, "--effect-drift", "RATE", "/s", negative=True) for d in args.effect_drift)
    from ..sensors import get_sensor

    sensors = tuple(get_sensor(s).name for s in args.sensor)  # UnknownSensor before any work
    if args.duration <= 3.0:
        raise UsageError(f"--duration {args.duration}: must exceed the 2.5 s rest and ramp")
    render = None
    if args.images:
        if args.exposure < 0 or args.image_noise < 0 or args.gain_jitter < 0 or args.supersample < 1:
            raise UsageError("--exposure, --image-noise and --gain-jitter must be ≥ 0, --supersample ≥ 1")
        render = RenderParams(supersample=args.supersample, exposure_s=args.exposure,
                              noise_grey=args.image_noise, gain_sigma=args.gain_jitter)
    config = SimConfig(trajectory=args.trajectory, duration=args.duration, seed=args.seed, effects=effects,
                       features=args.features, pixel_noise=args.pixel_noise,
                       distortion_model=args.distortion, progress=True, render=render,
                       image_scale=args.image_scale, sensors=sensors, walks=walks, drifts=drifts)
    sim = simulate(config)
    write_simulation(sim, args.out)
    ds = sim.dataset
    hidden = ', '.join([f'{k}={v}' for k, v in effects.items()] + [f'{k} walking {v}/√s' for k, v in walks.items()]
                       + [f'{k} drifting {v}/s' for k, v in drifts.items()]) or 'none'
    hidden += "".join(f"; {name}: {len(rec.measurements)} measurements" for name, rec in ds.aiding.items())
    if ds.tracks is None:
        w, h = ds.camera_sensor.resolution
        print(f"wrote {args.out}: {len(ds.imu)} IMU samples, {len(ds.images)} images {w}×{h} (PNG, no "
              f"tracks: run/diagnose track them); hidden: {hidden}")
    else:
        print(f"wrote {args.out}: {len(ds.imu)} IMU samples, {len(ds.images)} images, {len(ds.tracks)} "
              f"observations of {len(set(ds.tracks.feature_id.tolist()))} tracks; hidden: {hidden}")
    return 0
