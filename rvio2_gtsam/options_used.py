"""What summary.json and diagnosis.json record of the options in force (rvio2_gtsam/options.py), without
importing them: a run that was given no --config has the defaults, and the options module (which imports
every module it binds) is loaded only when a run changes them."""
from __future__ import annotations

import sys


def options_in_force():
    """The options in force (rvio2_gtsam/options.py ``Options``), or None when the options module is not loaded:
    then the defaults are."""
    module = sys.modules.get("rvio2_gtsam.options")
    return None if module is None else module.current()


def options_record() -> dict:
    """``{"changed": {group: {field: value}}}``: the tunables that differ from their defaults (empty: none)."""
    module = sys.modules.get("rvio2_gtsam.options")
    return {"changed": {}} if module is None else module.record()
