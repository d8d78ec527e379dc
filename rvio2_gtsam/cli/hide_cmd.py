"""``rvio2 hide DATASET --effect NAME=VALUE[,VALUE...] [--effect ...] --out DIR``: hide known physical
effects (CONVENTIONS §5) in a data set's real measurements, exactly, leaving its declared calibration
(sensor.yaml) unchanged, so that the diagnosis can be tested on real data with a known answer.

Writes the modified data set to DIR (CONVENTIONS §4; image files are not carried over: the tracks no
longer match them) and ``DIR/hidden.json``: ``{EFFECT: [value applied], ..., "dropped": {reason: count},
"source": DATASET}``. Values as docs/effects.md defines them: time_offset and extrinsic_rotation relative to the
declared calibration, camera intrinsics absolute, gyro/accel_intrinsics the absolute upper-triangular
D (nominal identity), gyro_g_sensitivity T_g column-major. The hidable effects are listed under
--effect below (rolling_shutter and extrinsic_translation need the scene depth). Formulas, signs and
exactness: docs/effects.md."""
from __future__ import annotations

from ..errors import UsageError

import json
from pathlib import Path

from .simulate_cmd import parse_effect
from .help import HelpFormatter, effects_help, plain
from .options import add_out_argument


def add_parser(sub) -> None:
    from ..sim.hide_real import HIDABLE_IN_REAL

    p = sub.add_parser("hide", help="hide a known effect in a data set's real measurements",
                       description=plain(__doc__), epilog=effects_help(), formatter_class=HelpFormatter)
    p.add_argument("dataset", type=Path, help="data set folder (EuRoC ASL layout + cam0/tracks.csv; docs/data_format.md)")
    p.add_argument("--effect", action="append", required=True, metavar="NAME=VALUE[,VALUE...]",
                   help=f"an effect to hide: {', '.join(HIDABLE_IN_REAL)}")
    add_out_argument(p, "output data set folder")


def run(args) -> int:
    from ..io import read_dataset, write_dataset
    from ..outputs import atomic_output_dir
    from ..sim.hide_real import hide_effects

    effects: dict[str, list[float]] = {}
    for text in args.effect:
        name, values = parse_effect(text)
        if name in effects:
            raise UsageError(f"--effect {text!r}: {name} given twice")
        effects[name] = values
    src, out = Path(args.dataset).resolve(), Path(args.out).resolve()
    if out == src or src in out.parents:
        raise UsageError(f"--out {args.out}: must not be the source data set {args.dataset} or inside it")
    ds = read_dataset(args.dataset)
    hidden, info = hide_effects(ds, effects)
    with atomic_output_dir(args.out) as tmp:
        write_dataset(tmp, hidden, omit_defaults=True)
        record = dict(info["effects"])
        record["dropped"] = info["dropped"]
        record["source"] = str(args.dataset)
        (Path(tmp) / "hidden.json").write_text(json.dumps(record, indent=2) + "\n")
    dropped = ", ".join(f"{k} {v}" for k, v in info["dropped"].items() if v) or "nothing"
    print(f"wrote {args.out}: hidden {', '.join(f'{k}={v}' for k, v in info['effects'].items())}; dropped {dropped}")
    return 0
