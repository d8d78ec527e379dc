"""``rvio2 config``: every tunable of the front end, the initialization, the noise measurement, the filters,
the smoother, the position sensor and the diagnosis, with its default, unit and reason, as one commented
YAML file (docs/cli.md). Save it, edit what you want to change, and pass it with
``--config FILE.yaml`` to track, run, diagnose, crosscheck or demo; the file as printed gives the same results
as no file. summary.json and diagnosis.json record the options that differed from the defaults."""
from __future__ import annotations

from .help import HelpFormatter, plain


def add_parser(sub) -> None:
    sub.add_parser("config", help="print every tunable as a commented YAML file (for --config)",
                   description=plain(__doc__), formatter_class=HelpFormatter)


def run(args) -> int:
    from ..options import DEFAULTS, to_yaml

    print(to_yaml(DEFAULTS), end="")
    return 0
