"""Mutation testing: plant each deliberate fault of CATALOGUE in a copy of the code and show which
test of the default suite kills it (fails), or that none does (the mutant survives).

    python benchmarks/mutants.py                 # every mutant -> docs/results/mutants.md
    python benchmarks/mutants.py --only cov_filter_quarter gate_disabled
    python benchmarks/mutants.py --list

Each mutant is one exact text replacement in one file (it must occur exactly once, so a refactor
that moves the line makes this script fail loudly rather than test nothing). The copy holds the
working tree's factors/, rvio2_gtsam/, tests/, notebooks/, benchmarks/ and pyproject.toml; it is run
with its own folder first on PYTHONPATH (the CLI subprocesses of the tests import the mutant too,
checked by a control run). Per mutant: first the test files most likely to kill it (``-x``: stop at
the first failure), then, if it survived, the whole default suite. A control "mutant" that changes
nothing must survive its tests: the harness itself is checked.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COPIED = ["factors", "rvio2_gtsam", "tests", "notebooks", "benchmarks", "pyproject.toml", "README.md", "docs"]


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str
    old: str
    new: str
    fault: str
    tests: tuple[str, ...]  # likely killers, run first


CATALOGUE = [
    Mutant("control", "factors/so3.py", "from __future__ import annotations",
           "from __future__ import annotations  # control: no change", "none (harness check: must survive)",
           ("tests/test_imu_term.py",)),
    # --- reported uncertainty
    Mutant("cov_filter_quarter", "rvio2_gtsam/filter/srf.py", "        return Y.T @ Y\n",
           "        return 0.25 * (Y.T @ Y)\n", "square-root filter reports σ half the truth (covariance × ¼)",
           ("tests/test_consistency.py",)),
    Mutant("cov_filter_double", "rvio2_gtsam/filter/srf.py", "        return Y.T @ Y\n",
           "        return 2.0 * (Y.T @ Y)\n", "square-root filter under-confident (covariance × 2)",
           ("tests/test_consistency.py",)),
    Mutant("cov_ekf_half", "rvio2_gtsam/filter/ekf.py", "        return self.P[np.ix_(c, c)].astype(float)",
           "        return 0.5 * self.P[np.ix_(c, c)].astype(float)", "EKF over-confident (covariance × ½)",
           ("tests/test_consistency.py", "tests/test_ekf.py")),
    Mutant("cov_smoother_double", "rvio2_gtsam/smoother/oracle.py", "        cov_GI = pose_covariance_in_G(R_G, p_G, cov)",
           "        cov_GI = 2.0 * pose_covariance_in_G(R_G, p_G, cov)", "smoother pose covariance × 2",
           ("tests/test_consistency.py", "tests/test_smoother.py")),
    Mutant("imu_noise_half", "factors/imu_term.py",
           "    q_noise = np.array([noise.gyro_noise_density ** 2] * 3 + [noise.accel_noise_density ** 2] * 3)",
           "    q_noise = 0.5 * np.array([noise.gyro_noise_density ** 2] * 3 + [noise.accel_noise_density ** 2] * 3)",
           "IMU white-noise covariance halved in the preintegration", ("tests/test_imu_term.py", "tests/test_consistency.py")),
    Mutant("pixel_sigma_wrong", "factors/camera_term.py", "    sigma = float(sigma_px)\n",
           "    sigma = 1.5 * float(sigma_px)\n", "camera residuals whitened with 1.5 × the pixel σ",
           ("tests/test_camera_term.py", "tests/test_filters.py", "tests/test_consistency.py")),
    # --- Jacobians and the filter's algebra
    Mutant("composition_jacobian_sign", "factors/composition.py", "    V_w[3:6, 0:3] = so3.skew(p_Rk1_G)",
           "    V_w[3:6, 0:3] = -so3.skew(p_Rk1_G)", "sign of one block of the composition Jacobian (eq. 48)",
           ("tests/test_composition_prior.py", "tests/test_ekf.py")),
    Mutant("camera_jacobian_rho_sign", "factors/camera_term.py",
           "    J_lam[:, :, 2] = np.einsum(\"oij,oj->oi\", G, dXo_drho - p_IC)",
           "    J_lam[:, :, 2] = np.einsum(\"oij,oj->oi\", G, dXo_drho + p_IC)",
           "sign of the lever arm in the inverse-depth Jacobian (∂r/∂ρ)", ("tests/test_camera_term.py",)),
    Mutant("camera_jacobian_p_sign", "factors/camera_term.py",
           "    J_p = -rho * np.einsum(\"oij,njk->oink\", A, Ra[:K]) * mask",
           "    J_p = rho * np.einsum(\"oij,njk->oink\", A, Ra[:K]) * mask",
           "sign of the relative-position Jacobian of the camera term", ("tests/test_camera_term.py",)),
    Mutant("row_rotation_off_by_one", "factors/row_motion.py",
           "    return [by_image.get(int(i)) for i in chain[1:]] if by_image else None",
           "    return [by_image.get(int(i)) for i in chain[:-1]] if by_image else None",
           "rolling-shutter row rotations taken from the previous interval (off by one)",
           ("tests/test_rolling_shutter.py", "tests/test_camera_term.py", "tests/test_gtsam_factors.py")),
    Mutant("marginalize_wrong_order", "rvio2_gtsam/filter/srf.py",
           "        R, _ = triangularize(self.R[:, np.r_[m, np.flatnonzero(~drop)]])",
           "        R, _ = triangularize(self.R[:, np.r_[np.flatnonzero(~drop), m]])",
           "Lemma 2 with the kept block first (marginalizes the wrong states)",
           ("tests/test_filter_equivalence.py", "tests/test_filters.py")),
    # --- filter decisions
    Mutant("relinearize_never", "rvio2_gtsam/filter/driver.py",
           "        if self.relinearize_above is not None and correction > self.relinearize_above and (",
           "        if self.relinearize_above is not None and correction > float(\"inf\") and (",
           "adaptive relinearization never triggered", ("tests/test_filters.py",)),
    Mutant("float32_ignored", "rvio2_gtsam/filter/driver.py",
           "self.init_mode, self.iterations, self.dtype = init, int(iterations), np.dtype(dtype)",
           "self.init_mode, self.iterations, self.dtype = init, int(iterations), np.dtype(np.float64)",
           "float32 requested, float64 used", ("tests/test_filters.py", "tests/test_ekf.py")),
    Mutant("gate_disabled", "rvio2_gtsam/sensors/camera/filter_part.py", "    return float(chi2.ppf(probability, dof))",
           "    return float(\"inf\")", "χ² gate of the landmark innovations disabled", ("tests/test_filters.py",)),
    Mutant("zero_velocity_off", "rvio2_gtsam/filter/driver.py",
           "        if k in self.rest_steps:  # at rest", "        if False:  # at rest",
           "zero-velocity term at rest never applied", ("tests/test_initialization.py", "tests/test_real_v101.py")),
    # --- time
    Mutant("td_sign_estimator", "factors/imu_term.py",
           "    steps = _midpoint_steps(t_ns, t0_cam_ns, t1_cam_ns, calib.t_d)",
           "    steps = _midpoint_steps(t_ns, t0_cam_ns, t1_cam_ns, -calib.t_d)",
           "time offset applied with the wrong sign in the IMU term (estimator)",
           ("tests/test_imu_term.py", "tests/test_foreign_data.py", "tests/test_real_v101.py")),
    Mutant("td_sign_simulator", "rvio2_gtsam/sim/camera.py",
           "    return t_cam + calib.t_d + np.asarray(v) / calib.camera.height * calib.t_r",
           "    return t_cam - calib.t_d + np.asarray(v) / calib.camera.height * calib.t_r",
           "time offset with the wrong sign in the simulator's exposure time",
           ("tests/test_simulator.py", "tests/test_render.py", "tests/test_diagnosis.py")),
    # --- sensor models
    Mutant("distortion_k2_sign", "factors/camera_model.py", "    d = 1.0 + r2 * (k1 + k2 * r2)\n",
           "    d = 1.0 + r2 * (k1 - k2 * r2)\n", "sign of k2 in the radial-tangential distortion",
           ("tests/test_camera_model.py",)),
    Mutant("accel_bias_sign", "factors/imu_term.py", "    a_raw = accel - b_a\n", "    a_raw = accel + b_a\n",
           "accelerometer bias added instead of subtracted", ("tests/test_imu_term.py", "tests/test_real_imu.py")),
    Mutant("g_sensitivity_sign", "factors/imu_term.py", "    w_raw = gyro - b_g - a @ calib.T_g.T\n",
           "    w_raw = gyro - b_g + a @ calib.T_g.T\n", "sign of the gyro's g-sensitivity T_g",
           ("tests/test_imu_term.py", "tests/test_simulator.py")),
    Mutant("gravity_velocity_dt", "factors/imu_term.py", "        Rv1 - (v0 + g * T + dv),",
           "        Rv1 - (v0 + g * T * 0.5 + dv),", "gravity's velocity change over an interval halved",
           ("tests/test_imu_term.py",)),
    # --- the diagnosis
    Mutant("ranking_reversed", "rvio2_gtsam/diagnosis/effect_tests.py", "    ordered = sorted(tests, key=key)",
           "    ordered = sorted(tests, key=key, reverse=True)", "the ranking of the candidate effects reversed",
           ("tests/test_diagnosis.py",)),
    Mutant("wald_halved", "rvio2_gtsam/diagnosis/effect_tests.py",
           "    W = float(d @ np.linalg.pinv(P, rcond=1e-12, hermitian=True) @ d)",
           "    W = 0.5 * float(d @ np.linalg.pinv(P, rcond=1e-12, hermitian=True) @ d)",
           "Wald statistic halved", ("tests/test_diagnosis.py",)),
    Mutant("bonferroni_off", "rvio2_gtsam/diagnosis/effect_tests.py", "    return alpha / max(n_candidates, 1)",
           "    return alpha * max(n_candidates, 1)", "family-wise threshold multiplied instead of divided",
           ("tests/test_diagnosis.py",)),
    Mutant("mad_constant", "rvio2_gtsam/estimator/noise.py", "MAD_TO_SIGMA = 1.4826",
           "MAD_TO_SIGMA = 1.0", "pixel σ measured as the raw MAD (no Gaussian factor)", ("tests/test_noise.py",)),
    # --- where the misfit lives and time variation
    Mutant("unexplained_ignored", "rvio2_gtsam/diagnosis/effect_tests.py", "    if rec and unexplained:\n",
           "    if False and unexplained:\n", "the verdict names a recommended refit that leaves the localized misfit",
           ("tests/test_misfit_location.py",)),
    Mutant("velocity_own_noise", "rvio2_gtsam/diagnosis/misfit_location.py",
           "    vel = _velocity_without_own_noise(lm, np.asarray(image_t_s, dtype=float)[img], uv)\n",
           "    vel = np.asarray(L.velocity_px_s, dtype=float).reshape(-1, 2)\n",
           "the along-motion residual projected on a velocity holding the observation's own noise",
           ("tests/test_misfit_location.py",)),
    Mutant("evidence_by_chi2", "rvio2_gtsam/diagnosis/effect_tests.py",
           "    if a.explains_data and comparable_gain(a) and comparable_gain(b) and a.predictive_gain != b.predictive_gain:\n",
           "    if a.chi2_per_dof_ungated != b.chi2_per_dof_ungated:\n        return -1 if a.chi2_per_dof_ungated < b.chi2_per_dof_ungated else 1\n"
           "    if a.explains_data and comparable_gain(a) and comparable_gain(b) and a.predictive_gain != b.predictive_gain:\n",
           "recommended effects ordered by their refits' χ²/dof, not by the evidence",
           ("tests/test_misfit_location.py", "tests/test_report.py")),
    Mutant("linear_drift_sign", "rvio2_gtsam/filter/srf.py", "        R[:, rate_columns] -= dt * R[:, effect_columns]\n",
           "        R[:, rate_columns] += dt * R[:, effect_columns]\n", "the square-root filter's linear drift step with F instead of F⁻¹",
           ("tests/test_drift.py",)),
    Mutant("consistent_ignores_location", "rvio2_gtsam/diagnosis/effect_tests.py",
           "        and not (location is not None and location.localized)\n", "        and True\n",
           "data called consistent although their residuals have a significant structure", ("tests/test_misfit_location.py",)),
    # --- plugins and options
    Mutant("lens_term_jacobian", "factors/effect_plugins/radial_k3.py", "        J_x[:, 0, 0] += k3 * r6\n",
           "        J_x[:, 0, 0] -= k3 * r6\n", "a lens term's Jacobian ∂δ/∂x_n with one sign wrong",
           ("tests/test_effect_plugin.py",)),
    Mutant("imu_term_jacobian_ignored", "factors/imu_term.py", "    U = M @ U\n", "    U = U\n",
           "the preintegration's Jacobians without an IMU term's ∂δ/∂[ω; a]", ("tests/test_effect_plugin.py",)),
    Mutant("options_not_in_importers", "rvio2_gtsam/options.py",
           "                if m is not module and getattr(m, name, None) is old:\n",
           "                if False:\n", "an option left at its default where the constant was imported by name",
           ("tests/test_options.py",)),
    Mutant("config_file_ignored", "rvio2_gtsam/cli/main.py", "            apply(from_yaml(args.config))\n",
           "            from_yaml(args.config)\n", "--config read but not put in force", ("tests/test_options.py",)),
]


def _copy(dst: Path) -> None:
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".ipynb_checkpoints"))
        elif src.exists():
            shutil.copy2(src, dst / name)


def _apply(copy: Path, m: Mutant) -> None:
    f = copy / m.path
    text = f.read_text()
    n = text.count(m.old)
    if n != 1:
        raise SystemExit(f"mutant {m.name}: {m.path} holds the text to replace {n} times (must be 1): {m.old!r}")
    f.write_text(text.replace(m.old, m.new))


def _pytest(copy: Path, args: list[str], timeout: float) -> tuple[str | None, float, str]:
    """Run pytest in the copy; the first failing test's id (None: all passed), seconds, tail of the output."""
    env = dict(os.environ, PYTHONPATH=str(copy) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               PYTHONDONTWRITEBYTECODE="1")
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider", *args],
                           cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "(timeout)", time.perf_counter() - t0, ""
    dt = time.perf_counter() - t0
    out = r.stdout + r.stderr
    if r.returncode == 0:
        return None, dt, out[-500:]
    if r.returncode == 5:
        raise SystemExit(f"no tests collected for {args}")
    hit = re.search(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
    return (hit.group(1) if hit else f"(pytest exit {r.returncode})"), dt, out[-1500:]


def _check_import(copy: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(copy))
    r = subprocess.run([sys.executable, "-c", "import rvio2_gtsam, factors; print(rvio2_gtsam.__file__, factors.__file__)"],
                       cwd=copy.parent, env=env, capture_output=True, text=True)  # not the repo: PYTHONPATH must win
    if str(copy) not in r.stdout:
        raise SystemExit(f"the copy is not what gets imported: {r.stdout} {r.stderr}")


def run_mutant(m: Mutant, workdir: Path, full: bool, timeout: float) -> dict:
    copy = workdir / m.name
    if copy.exists():
        shutil.rmtree(copy)
    copy.mkdir(parents=True)
    _copy(copy)
    _apply(copy, m)
    _check_import(copy)
    killer, dt, tail = _pytest(copy, list(m.tests), timeout)
    stage = "targeted"
    if killer is None and full and m.name != "control":
        killer, dt2, tail = _pytest(copy, [], timeout * 4)
        dt += dt2
        stage = "whole suite"
    shutil.rmtree(copy, ignore_errors=True)
    return {"mutant": m, "killer": killer, "seconds": dt, "stage": stage, "tail": tail}


def _previous_rows(path: Path) -> dict:
    """Rows of an existing table (name -> {"killer", "seconds", "stage"}), for --update."""
    rows = {}
    by_name = {m.name: m for m in CATALOGUE}
    if not path.is_file():
        return rows
    for line in path.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0] in by_name:
            k = cells[3]
            killer = None if k.startswith("survived") or k.startswith("**survived") else k.strip("`")
            stage = "whole suite" if "whole suite" in k else "targeted"
            rows[cells[0]] = {"mutant": by_name[cells[0]], "killer": killer, "seconds": float(cells[4]), "stage": stage}
    return rows


def table(rows: list[dict]) -> str:
    killed = [r for r in rows if r["mutant"].name != "control" and r["killer"]]
    real = [r for r in rows if r["mutant"].name != "control"]
    lines = ["# Mutation testing: deliberate faults against the default test suite", "",
             f"`python benchmarks/mutants.py` ({len(real)} mutants; {time.strftime('%Y-%m-%d')}).", "",
             "Each fault is planted in a copy of the code (one exact text replacement); the test files most "
             "likely to catch it run first (`pytest -x`), and a mutant they miss runs against the whole default "
             "suite. *Killed by* is the first failing test. The control changes nothing and must survive.", "",
             f"**Killed: {len(killed)} of {len(real)}** (survival rate {100 * (1 - len(killed) / max(len(real), 1)):.0f} %).", "",
             "| mutant | fault | file | killed by | s |", "|---|---|---|---|---:|"]
    for r in rows:
        m = r["mutant"]
        k = r["killer"]
        if m.name == "control":
            k = "survived (as it must)" if k is None else f"**control killed: {k}** (harness broken)"
        else:
            k = f"`{k}`" if k else f"**survived** ({r['stage']})"
        lines.append(f"| {m.name} | {m.fault} | `{m.path}` | {k} | {r['seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="*", help="mutant names (default: all)")
    p.add_argument("--list", action="store_true", help="list the catalogue and exit")
    p.add_argument("--no-full", action="store_true", help="do not run the whole suite for survivors of their targeted tests")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per targeted pytest run")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "mutants.md")
    p.add_argument("--update", action="store_true",
                   help="keep the rows of the existing --out table for the mutants not run now")
    args = p.parse_args(argv)
    if args.list:
        for m in CATALOGUE:
            print(f"{m.name:28s} {m.path:40s} {m.fault}")
        return 0
    chosen = [m for m in CATALOGUE if not args.only or m.name in args.only]
    unknown = set(args.only or []) - {m.name for m in CATALOGUE}
    if unknown:
        raise SystemExit(f"unknown mutants: {', '.join(sorted(unknown))}")
    workdir = Path(tempfile.mkdtemp(prefix="rvio2_mutants_"))
    (workdir / "shared").symlink_to(ROOT.parent / "shared")  # tests find ../shared next to the copy
    rows = []
    try:
        for m in chosen:
            r = run_mutant(m, workdir, not args.no_full, args.timeout)
            rows.append(r)
            print(f"{m.name:28s} {'killed by ' + r['killer'] if r['killer'] else 'SURVIVED'}  ({r['seconds']:.0f} s)",
                  flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    if args.update:
        merged = _previous_rows(args.out) | {r["mutant"].name: r for r in rows}
        rows = [merged[m.name] for m in CATALOGUE if m.name in merged]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(table(rows))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
