"""Every tunable in one place (rvio2_gtsam/options.py): each numeric module constant is an option or says why
it is not; `rvio2 config` prints a file that gives the same results as no file; `--config` changes a run, in
this process and in the diagnosis's workers, and the JSON files record it; a bad file is one line."""
from __future__ import annotations

import ast
import dataclasses
import importlib
import json
from dataclasses import fields
from pathlib import Path

import pytest

from rvio2_gtsam import options as O

from conftest import one_line_error, rvio2

ROOT = Path(__file__).resolve().parents[1]


def _numeric(node) -> bool:
    if isinstance(node, ast.Constant):
        return isinstance(node.value, (int, float)) and not isinstance(node.value, bool)
    if isinstance(node, ast.UnaryOp):
        return _numeric(node.operand)
    if isinstance(node, ast.BinOp):
        return _numeric(node.left) and _numeric(node.right)
    if isinstance(node, ast.Tuple):
        return bool(node.elts) and all(_numeric(e) for e in node.elts)
    return False


def _module_numbers():
    """``"module:NAME"`` of every module-level UPPER_CASE constant of rvio2_gtsam/ and factors/ set to a number."""
    out = []
    for path in sorted([*(ROOT / "rvio2_gtsam").rglob("*.py"), *(ROOT / "factors").rglob("*.py")]):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).replace(".__init__", "")
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.Assign):
                targets, value = [t for t in node.targets if isinstance(t, ast.Name)], node.value
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
                targets, value = [node.target], node.value
            else:
                continue
            out += [f"{module}:{t.id}" for t in targets if t.id.lstrip("_").isupper() and _numeric(value)]
    return out


def _bound():
    return {f.metadata["binds"]: (g, f) for _, g in O.bound_groups(O.DEFAULTS) for f in fields(g)}


def test_every_numeric_module_constant_is_an_option_or_says_why_not():
    bound = _bound()
    loose = [b for b in _module_numbers() if b not in bound and O.not_an_option(b) is None]
    assert not loose, f"numeric constants that are neither options (rvio2_gtsam/options.py) nor NOT_OPTIONS: {loose}"
    for binds, (group, f) in bound.items():  # each option binds a constant that exists, at its default
        module, name = binds.split(":")
        assert getattr(importlib.import_module(module), name) == getattr(group, f.name), binds
        assert f.metadata["why"], binds


def test_the_printed_file_is_the_defaults_and_reads_back_as_them(tmp_path):
    r = rvio2("config")
    assert r.returncode == 0 and r.stdout == O.to_yaml(O.DEFAULTS)
    path = tmp_path / "c.yaml"
    path.write_text(r.stdout)
    assert O.from_yaml(path) == O.DEFAULTS
    assert O.as_dict(O.from_yaml(path)) == O.as_dict(O.DEFAULTS)
    for f in fields(O.Options):  # every group and every field is in the file, with its unit or reason
        assert f"\n{f.name}:" in "\n" + r.stdout
        for g in fields(getattr(O.DEFAULTS, f.name)):
            assert f"\n  {g.name}: " in r.stdout, (f.name, g.name)


@pytest.mark.parametrize("text, words", [
    ("filter:\n  gate_probabilty: 0.9\n", ["c.yaml:2", "unknown option filter.gate_probabilty", "gate_probability"]),
    ("filtre:\n  gate_probability: 0.9\n", ["c.yaml:1", "unknown group 'filtre'"]),
    ("diagnosis:\n  alpha: often\n", ["c.yaml:2", "diagnosis.alpha: expected float"]),
    ("diagnosis:\n  chi2_band: [0.8]\n", ["c.yaml:2", "diagnosis.chi2_band: expected a list of 2 values"]),
    ("diagnosis: [1, 2\n", ["c.yaml", "not YAML"]),
])
def test_a_bad_options_file_is_one_line_and_exit_2(tmp_path, text, words):
    (tmp_path / "c.yaml").write_text(text)
    r = rvio2("run", tmp_path / "nowhere", "--config", tmp_path / "c.yaml", "--out", tmp_path / "out")
    one_line_error(r, *words)
    assert not (tmp_path / "out").exists()


def test_config_file_of_the_defaults_gives_the_same_run_and_a_change_is_recorded(tmp_path, small_dataset):
    """`rvio2 config > c.yaml && rvio2 run D --config c.yaml` is `rvio2 run D`; a changed gate changes the fit
    and summary.json says which option changed."""
    (tmp_path / "c.yaml").write_text(rvio2("config").stdout)
    runs = {}
    try:
        for name, extra in [("plain", []), ("defaults", ["--config", tmp_path / "c.yaml"])]:
            r = rvio2("run", small_dataset, "--estimator", "filter", "--pixel-noise", "1", "--out", tmp_path / name, *extra)
            assert r.returncode == 0, r.stderr[-1500:]
            runs[name] = json.loads((tmp_path / name / "summary.json").read_text())
        (tmp_path / "g.yaml").write_text("filter:\n  gate_probability: 0.5\n")
        r = rvio2("run", small_dataset, "--estimator", "filter", "--pixel-noise", "1", "--out", tmp_path / "gate",
                  "--config", tmp_path / "g.yaml")
        assert r.returncode == 0, r.stderr[-1500:]
        runs["gate"] = json.loads((tmp_path / "gate" / "summary.json").read_text())
    finally:
        O.apply(O.DEFAULTS)  # the in-process CLI put the file's options in force
    timing = {"ms_per_step"}
    plain, same, gate = ({k: v for k, v in runs[n].items() if k not in timing} for n in ("plain", "defaults", "gate"))
    assert same == plain and plain["tunables"] == {"changed": {}}
    assert gate["tunables"] == {"changed": {"filter": {"gate_probability": 0.5}}}
    assert gate["skipped"]["chi2_gate"] > plain["skipped"]["chi2_gate"]
    assert (tmp_path / "plain" / "trajectory.tum").read_text() == (tmp_path / "defaults" / "trajectory.tum").read_text()


def test_options_reach_every_module_that_imported_the_constant_and_the_diagnosis_workers():
    """``apply`` rebinds a constant where it is defined and where it was imported by name; the diagnosis's
    worker processes start with the parent's options."""
    from rvio2_gtsam.diagnosis import drift, effect_tests, pool, report_html

    changed = dataclasses.replace(O.DEFAULTS, diagnosis=dataclasses.replace(O.DEFAULTS.diagnosis, alpha=0.01))
    try:
        O.apply(changed)
        assert effect_tests.ALPHA == drift.ALPHA == report_html.ALPHA == 0.01 and O.current() is changed
        with pool._pool(1) as workers:
            assert workers.submit(_alpha_in_worker).result(timeout=120) == 0.01
    finally:
        O.apply(O.DEFAULTS)
    assert effect_tests.ALPHA == drift.ALPHA == report_html.ALPHA == O.DEFAULTS.diagnosis.alpha
    with pool._pool(1) as workers:
        assert workers.submit(_alpha_in_worker).result(timeout=120) == O.DEFAULTS.diagnosis.alpha


def _alpha_in_worker() -> float:
    from rvio2_gtsam.diagnosis import effect_tests

    return effect_tests.ALPHA


def test_the_front_end_takes_its_options_at_call_time():
    from rvio2_gtsam.frontend import tracker

    changed = dataclasses.replace(O.DEFAULTS, frontend=dataclasses.replace(O.DEFAULTS.frontend, max_features=17))
    try:
        O.apply(changed)
        assert tracker._options_in_force().max_features == 17
    finally:
        O.apply(O.DEFAULTS)
    assert tracker._options_in_force() == tracker.TrackerParams()
