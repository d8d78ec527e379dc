"""The effect registry is the one source of every list of effects: each term's, the diagnosis's, `rvio2
hide`'s, and the docs' (factors/effects.py ``Effect`` fields, ``entering``, ``effects_where``)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from factors.effects import EFFECTS, PLUGIN_EFFECTS, EffectError, effects_where, entering, get_effect

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_each_terms_effects_are_the_registrys():
    from factors.altimeter_term import ALTIMETER_EFFECTS
    from factors.camera_term import CAMERA_EFFECTS
    from factors.gravity_magnitude import SCALE_EFFECTS
    from factors.imu_term import IMU_EFFECTS
    from factors.position_term import POSITION_EFFECTS
    from factors.rest_prior import REST_EFFECTS
    from rvio2_gtsam.diagnosis.effect_tests import RADTAN_ONLY
    from rvio2_gtsam.sensors.camera.filter_part import INTRINSIC_EFFECTS
    from rvio2_gtsam.sim.hide_real import HIDABLE_IN_REAL, NOT_HIDABLE

    assert CAMERA_EFFECTS == entering("camera") and IMU_EFFECTS == entering("imu")
    assert POSITION_EFFECTS == entering("position") and ALTIMETER_EFFECTS == entering("altimeter")
    assert REST_EFFECTS == effects_where(at_rest=True) and SCALE_EFFECTS == effects_where(frees_scale=True)
    assert INTRINSIC_EFFECTS == effects_where(projection=True)
    assert RADTAN_ONLY == effects_where(lens_model="radial-tangential")
    assert set(HIDABLE_IN_REAL) | set(NOT_HIDABLE) == set(EFFECTS) and not set(HIDABLE_IN_REAL) & set(NOT_HIDABLE)
    for name, e in EFFECTS.items():
        assert e.enters, f"{name} enters no term"
        assert bool(e.hidden_in_real) != bool(e.not_hidable), f"{name}: hidable or a reason, one of them"


def test_every_effect_is_in_the_docs_as_the_registry_has_it():
    conventions = (DOCS / "conventions.md").read_text().split("## 5.")[1].split("## 6.")[0]
    effects_md = (DOCS / "effects.md").read_text()
    table = effects_md.split("## Magnitudes used in the tests")[1].split("\n\n")[1]
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(\w+)` \|[^|]*\| ([^|]*)\|", table, re.M)}
    for name, e in EFFECTS.items():
        if name in PLUGIN_EFFECTS and name not in rows:
            continue  # a plugin documents itself (next test); the shipped one is in the tables too
        assert f"`{name}`" in conventions, f"{name} missing from docs/conventions.md §5"
        assert name in rows, f"{name} missing from docs/effects.md's hiding table"
        assert rows[name].strip().startswith("yes") == bool(e.hidden_in_real), (name, rows[name])


def test_a_plugin_effect_documents_itself():
    """A plugin effect is its file and its name in PLUGINS (docs/adding_an_effect.md): its module docstring
    states the physics, its entry the meaning, the report's explanation and the magnitude it is studied at."""
    import importlib

    from rvio2_gtsam.diagnosis.explanations import SIGNATURES

    assert PLUGIN_EFFECTS, "no plugin effect: the worked example of docs/adding_an_effect.md is missing"
    for name, module in PLUGIN_EFFECTS.items():
        e = get_effect(name)
        assert len((importlib.import_module(module).__doc__ or "").strip()) > 80, module
        assert e.meaning and e.signature and SIGNATURES[name] == e.signature and e.study_value is not None, name


def test_an_effect_of_another_lens_model_is_refused_by_its_declared_field():
    from factors.calibration import Calibration, CameraIntrinsics

    import numpy as np

    calib = Calibration(camera=CameraIntrinsics(752, 480, 458.0, 457.0, 367.0, 248.0, "equidistant", np.zeros(4)))
    for name in effects_where(lens_model="radial-tangential"):
        e = get_effect(name)
        with pytest.raises(EffectError, match="radial-tangential model only"):
            e.applied(calib, calib, np.zeros(e.dim))
    e = get_effect("focal_length")  # no lens model declared: any camera
    assert np.allclose(e.value(e.applied(calib, calib, [460.0, 459.0]), calib), [460.0, 459.0])


def test_every_planted_fault_of_the_mutation_study_still_finds_its_text():
    """benchmarks/mutants.py plants each fault by one exact text replacement: after a refactor every text
    must still occur exactly once, else the mutant tests nothing."""
    import dataclasses
    import importlib.util
    import sys

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("mutants", root / "benchmarks" / "mutants.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["mutants"] = module
    spec.loader.exec_module(module)
    counts = {m.name: (root / m.path).read_text().count(m.old) for m in module.CATALOGUE
              if dataclasses.is_dataclass(m)}
    assert counts and all(n == 1 for n in counts.values()), {k: n for k, n in counts.items() if n != 1}
