"""EuRoC MH_01, real ADIS16448 IMU + real Leica MS50 positions (no images): the diagnosis loop on
real measurements with the position-sensor term (docs/adding_a_sensor.md).

1. diagnose the base model (lever arm 0, time offset 0) from the rest period (22 s) to the end;
2. add the position effects, run the square-root filter: lever arm vs leica0/sensor.yaml T_BS,
   position residual RMS, χ²/dof over a sweep of the position noise σ_p;
3. orientation and position error against the ground-truth pose, before and after;
4. whitened IMU residuals over the run (the recorded "after" fit);
5. the diagnosis with the position effects in the model: the IMU intrinsic effects (observable or
   not, estimates ± σ), compared with the self-calibration paper §12.1.

One command: ``python benchmarks/real_mh01.py`` (≈ 5 min on 2 cores) writes docs/results/real_mh01.md,
its PNG figures and the two diagnosis.json files under docs/results/real_mh01/.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "euroc_mh01"
OUT = ROOT / "docs" / "results"
POSITION = ("position_lever_arm", "position_time_offset")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load(start, end):
    from rvio2_gtsam.estimator.steps import slice_dataset
    from rvio2_gtsam.io import read_dataset
    from rvio2_gtsam.io.tum import read_tum

    ds = read_dataset(DATA)
    ds.groundtruth = read_tum(DATA / "groundtruth_pose.txt")
    return slice_dataset(ds, start, end)


def diag_table(js) -> list[str]:
    rows = ["| rank | effect | Wald χ² | dof | log10 p | LR χ² | observable | finding | plausible | estimate ± σ | "
            "σ_post/σ_prior (max) | refit χ²/dof |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, e in enumerate(js["effects"], 1):
        est = ", ".join(f"{v:.4g} ± {s:.2g}" for v, s in zip(e["estimate"], e["sigma"]))
        lr = (e.get("likelihood_ratio") or {}).get("statistic")
        rows.append(f"| {i} | `{e['name']}` | {e['statistic']:.4g} | {e['dof']} | {e['log10_p']:.1f} | "
                    f"{'–' if lr is None else f'{lr:.4g}'} | "
                    f"{'yes' if e['observable'] else 'no'} | {'**yes**' if e['finding'] else 'no'} | "
                    f"{'yes' if e.get('plausible', True) else '**no**'} | {est} | "
                    f"{max(e['sigma_ratio']):.2f} | {e['refit']['chi2_per_dof']:.3f} |")
    return rows


IMU_TS = (0.05, 0.1, 0.2, 0.5, 1.0)  # interval lengths of the IMU-vs-ground-truth test [s]
ACCEL_SCALES = (2.0, 3.0, 5.0)  # accel white-noise scales tried at σ_p = 5 mm
CHOSEN_IMU_SCALE = (1.0, 3.0)  # (gyro, accel): §4


def imu_vs_truth(ds, noise, start_ns, bias_knot_s=20.0):
    """§4: the IMU term at the ground-truth states (rvio2_gtsam.diagnosis.imu_truth), real and simulated."""
    from rvio2_gtsam.diagnosis import imu_truth as it

    gt = ds.groundtruth
    truth = it.TruthSpline.from_groundtruth(gt)
    end_ns = int(gt.t_ns[-1]) - int(0.2e9)
    st = it.interval_stamps(ds.imu.t_ns, 0.5, start_ns, end_ns)
    out = {}
    for label, imu in (("real", ds.imu), ("simulated", None)):
        if imu is None:
            imu = it.simulated_imu(ds.imu, truth, noise, out["real"]["bias"], out["real"]["tilt"])
        bias, tilt, knots, c = it.fit_biases(imu, truth, st, noise, bias_knot_s)
        runs = {T: it.interval_residuals(imu, truth, T, start_ns, end_ns, noise, bias, tilt) for T in IMU_TS}
        out[label] = {"bias": bias, "tilt": tilt, "knots": knots, "coef": c, "runs": runs}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=float, default=22.0)
    ap.add_argument("--end", type=float, default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sigmas", default="0.003,0.004,0.005,0.006,0.008", help="position noise sweep [m]")
    args = ap.parse_args(argv)
    from dataclasses import replace

    from rvio2_gtsam.diagnosis.recording import fit
    from rvio2_gtsam.diagnosis.report import diagnose, write_diagnosis
    from rvio2_gtsam.diagnosis.terminal import summary_lines
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import ate_against_groundtruth, summary_json
    from rvio2_gtsam.io.euroc import read_T_BS

    t_all = time.perf_counter()
    ds = load(args.start, args.end)
    base = model_for(ds)
    lines = []
    # 1. diagnose the base model
    t0 = time.perf_counter()
    d0 = diagnose(ds, base, workers=args.workers)
    js0 = write_diagnosis(OUT / "real_mh01" / "base", d0, None)
    (OUT / "real_mh01" / "base" / "report.html").unlink(missing_ok=True)
    print("\n".join(summary_lines(js0)), f"({time.perf_counter() - t0:.0f} s)")
    # 1b. the loop: add the first finding, diagnose again
    added = js0["after"]["added"] if "after" in js0 else None
    js0b = None
    if added is not None:
        t0 = time.perf_counter()
        d0b = diagnose(ds, base.with_effect(added), workers=args.workers)
        js0b = write_diagnosis(OUT / "real_mh01" / f"with_{added}", d0b, None)
        (OUT / "real_mh01" / f"with_{added}" / "report.html").unlink(missing_ok=True)
        print("\n".join(summary_lines(js0b)), f"({time.perf_counter() - t0:.0f} s)")
    # 2. the model with the position effects (its recorded fit: the same estimate as `rvio2 run --estimator filter`)
    full = model_for(ds, POSITION)
    after = fit(ds, full)
    before = d0.base
    s_after, s_before = summary_json(after.result, ds), summary_json(before.result, ds)
    T_BS = read_T_BS(DATA / "mav0" / "leica0" / "sensor.yaml")
    lever = np.asarray(s_after["effects"]["position_lever_arm"]["value"])
    lever_sig = np.asarray(s_after["effects"]["position_lever_arm"]["sigma"])
    tp = s_after["effects"]["position_time_offset"]
    sweep = []
    for sig in [float(x) for x in args.sigmas.split(",")]:
        r = fit(ds, replace(full, sensor_noise=full.sensor_noise | {"position": sig})).result
        sweep.append((sig, r.chi2_per_dof, r.residual_rms["position"], r.innovation_rms["position"],
                      r.effects["position_lever_arm"][-1], r.effects["position_time_offset"][-1][0]))
        print(f"sigma_p {sig}: chi2/dof {r.chi2_per_dof:.3f}")
    # 2b. the IMU noise inflation (§4): accel white-noise scales at σ_p = 5 mm
    scaled = []
    for k_a in ACCEL_SCALES:
        r = fit(ds, model_for(ds, POSITION, imu_noise_scale=(1.0, k_a))).result
        la = r.effects["position_lever_arm"][-1]
        scaled.append((k_a, r.chi2_per_dof, r.residual_rms["position"], r.innovation_rms["position"], la,
                       float(np.linalg.norm(la - T_BS[:3, 3])), r.effects["position_time_offset"][-1][0]))
        print(f"accel noise x{k_a}: chi2/dof {r.chi2_per_dof:.3f}")
    chosen = model_for(ds, POSITION, imu_noise_scale=CHOSEN_IMU_SCALE)
    after_s = fit(ds, chosen)
    s_after_s = summary_json(after_s.result, ds)
    # 4a. the real IMU against the ground truth
    t0 = time.perf_counter()
    start_ns = int(ds.imu.t_ns[0])
    ivt = imu_vs_truth(ds, base.imu_noise, start_ns)
    print(f"IMU vs ground truth ({time.perf_counter() - t0:.0f} s)")
    # 3. errors against the ground truth, before and after
    a0, a1 = ate_against_groundtruth(before.result, ds), ate_against_groundtruth(after.result, ds)
    a2 = ate_against_groundtruth(after_s.result, ds)
    g1 = ate_against_groundtruth(after.result, ds, frame="estimator")
    late = (a1.t_ns - a1.t_ns[0]) * 1e-9 > 40.0
    late_m = float(np.sqrt(np.mean(a1.position_errors_m[late] ** 2)))
    late_deg = float(np.sqrt(np.mean(a1.angle_errors_deg[late] ** 2)))
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for a, lab in ((a0, "before (base model)"), (a1, "after (+ lever arm, + time offset)"),
                   (a2, f"after, accel noise x{CHOSEN_IMU_SCALE[1]:g}")):
        t = (a.t_ns - a.t_ns[0]) * 1e-9
        axes[0].plot(t, a.position_errors_m * 100, lw=0.7, label=f"{lab}: RMS {a.rmse_m * 100:.1f} cm")
        axes[1].plot(t, a.angle_errors_deg, lw=0.7, label=f"{lab}: RMS {a.rmse_deg:.2f}°")
    axes[0].set_ylabel("position error [cm]")
    axes[1].set_ylabel("orientation error [deg]")
    axes[1].set_xlabel(f"time since {args.start:g} s into the recording [s]")
    for ax in axes:
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title("IMU pose vs ground truth (position-and-yaw alignment), square-root filter", fontsize=9)
    fig.tight_layout()
    fig.savefig(OUT / "real_mh01_errors.png", dpi=110)
    plt.close(fig)
    # 4. whitened IMU residuals and position residuals over the run
    from rvio2_gtsam.diagnosis.aiding_figures import aiding_residual_figure, imu_time_figure
    from rvio2_gtsam.sensors import get_sensor

    both = {"before": before, "after": after}
    figs = aiding_residual_figure(get_sensor("position"), both, OUT, prefix="real_mh01_") | imu_time_figure(both, OUT, prefix="real_mh01_")
    w = after.imu.residual
    imu_rms = {k: float(np.sqrt(np.mean(w[:, sl] ** 2))) for k, sl in
               (("rotation", slice(0, 3)), ("position", slice(3, 6)), ("velocity", slice(6, 9)),
                ("b_g", slice(9, 12)), ("b_a", slice(12, 15)))}
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True, sharey="row")
    for c, T in enumerate((0.05, 0.5)):
        for lab, style in (("real", "-"), ("simulated", ":")):
            rr = ivt[lab]["runs"][T]
            t = (rr.t_ns - rr.t_ns[0]) * 1e-9
            n = max(1, int(round(5.0 / T)))  # 5 s running mean
            for i, (name, _) in enumerate((("rotation", 0), ("position", 1), ("velocity", 2))):
                y = np.convolve(rr.chi2_block[:, i] / 3.0, np.ones(n) / n, mode="same")
                axes[i, c].semilogy(t, y, style, lw=0.8, label=f"{lab} (mean {np.mean(rr.chi2_block[:, i]) / 3:.2f})")
                axes[i, c].set_ylabel(f"{name} χ²/dof", fontsize=8)
                axes[i, c].grid(alpha=0.3)
                axes[i, c].legend(fontsize=7)
        axes[0, c].set_title(f"IMU term at the ground truth, {T * 1000:.0f} ms intervals, 5 s running mean, "
                             "imu0/sensor.yaml noise", fontsize=8)
        axes[-1, c].set_xlabel(f"time since {args.start:g} s [s]")
    fig.tight_layout()
    fig.savefig(OUT / "real_mh01_imu_vs_groundtruth.png", dpi=110)
    plt.close(fig)
    # 5. the diagnosis with the position effects in the model: the IMU intrinsics
    t0 = time.perf_counter()
    d1 = diagnose(ds, full, workers=args.workers)
    js1 = write_diagnosis(OUT / "real_mh01" / "with_position", d1, None)
    (OUT / "real_mh01" / "with_position" / "report.html").unlink(missing_ok=True)
    print("\n".join(summary_lines(js1)), f"({time.perf_counter() - t0:.0f} s)")

    # ---------------------------------------------------------------- report
    first2 = [e["name"] for e in js0["effects"][:2]]
    lines += [
        "# EuRoC MH_01: real IMU + Leica positions, the position-sensor term and the diagnosis",
        "",
        f"`python benchmarks/real_mh01.py` ({time.perf_counter() - t_all:.0f} s on this 2-core machine). Data: "
        f"../shared/data/euroc_mh01 from {args.start:g} s into the recording (the rest period, 22–44 s) to the end "
        f"({len(before.result.t_ns)} steps, one per Leica measurement, ~17 Hz with gaps); ground truth "
        "`groundtruth_pose.txt` (`--groundtruth`). Square-root filter (R-VIO2), σ_p = "
        f"{full.position_noise * 1000:.0f} mm per axis unless stated. Model and frames: docs/adding_a_sensor.md.",
        "",
        "Command-line equivalent of step 2: `rvio2 run ../shared/data/euroc_mh01 --estimator filter --with position_lever_arm "
        "--with position_time_offset --groundtruth ../shared/data/euroc_mh01/groundtruth_pose.txt --start 22 --out DIR`.",
        "",
        "## 1. Diagnosis of the base model (lever arm 0, time offset 0)",
        "",
        f"`rvio2 diagnose` → consistent: **{js0['consistent']}**, χ²/dof of the position innovations "
        f"{js0['chi2_per_dof']:.2f} over {js0['dof']} dof (band {js0['chi2_band'][0]:.3f}–{js0['chi2_band'][1]:.3f}). "
        f"Ranked first: {', '.join(f'`{n}`' for n in first2)}. Candidates are the effects of the sensors present "
        f"(camera effects skipped: no camera).",
        "",
        *diag_table(js0),
        "",
        *([f"The loop: `{added}` added (the first finding), diagnosed again → consistent: **{js0b['consistent']}**, "
           f"χ²/dof {js0b['chi2_per_dof']:.3f}; ranked first: `{js0b['effects'][0]['name']}`.", "",
           *diag_table(js0b), ""] if js0b is not None else []),
        "## 2. Adding the two position effects",
        "",
        "| | value | σ | leica0/sensor.yaml T_BS | error |",
        "|---|---|---|---|---|",
    ]
    for i, c in enumerate("xyz"):
        lines.append(f"| lever arm {c} [cm] | {lever[i] * 100:.2f} | {lever_sig[i] * 100:.2f} | {T_BS[i, 3] * 100:.2f} | "
                     f"{(lever[i] - T_BS[i, 3]) * 100:+.2f} |")
    lines += [
        f"| time offset t_p [ms] | {tp['value'][0] * 1e3:.1f} | {tp['sigma'][0] * 1e3:.2f} | – (the Leica lags the IMU) | |",
        "",
        f"Lever-arm error norm **{np.linalg.norm(lever - T_BS[:3, 3]) * 100:.2f} cm**. Position residual at the estimate "
        f"(RMS per coordinate) **{s_after['residual_rms']['position'] * 100:.2f} cm** "
        f"(3-D: {np.sqrt(3) * s_after['residual_rms']['position'] * 100:.2f} cm), innovation "
        f"{s_after['innovation_rms']['position'] * 100:.2f} cm; χ²/dof **{s_after['chi2_per_dof']:.3f}** "
        f"(base model: residual {s_before['residual_rms']['position'] * 100:.2f} cm, χ²/dof {s_before['chi2_per_dof']:.2f}). "
        f"T_WG (ψ, t): {np.round(s_after['position_frame']['value'], 4).tolist()} ± "
        f"{np.round(s_after['position_frame']['sigma'], 4).tolist()}.",
        "",
        "Position noise sweep (same data, same model):",
        "",
        "| σ_p [mm] | χ²/dof | residual RMS [mm] | innovation RMS [mm] | lever arm [cm] | t_p [ms] |",
        "|---|---|---|---|---|---|",
    ]
    for sig, c, rr, ri, la, t_p in sweep:
        lines.append(f"| {sig * 1e3:.0f} | {c:.3f} | {rr * 1e3:.2f} | {ri * 1e3:.2f} | "
                     f"{', '.join(f'{x * 100:.2f}' for x in la)} | {t_p * 1e3:.1f} |")
    lines += [
        "",
        f"IMU noise inflation (§4): accelerometer white-noise density × k_a (gyro × 1, random walks kept), σ_p = "
        f"{full.position_noise * 1000:.0f} mm (`--imu-noise-scale 1,K_A` on `rvio2 run` / `rvio2 diagnose`; "
        "`model_for(..., imu_noise_scale=(1, k_a))`):",
        "",
        "| k_a | χ²/dof | residual RMS [mm] | innovation RMS [mm] | lever arm [cm] | lever-arm error [cm] | t_p [ms] |",
        "|---|---|---|---|---|---|---|",
        "| 1 (sensor.yaml) | " + f"{s_after['chi2_per_dof']:.3f} | {s_after['residual_rms']['position'] * 1e3:.2f} | "
        f"{s_after['innovation_rms']['position'] * 1e3:.2f} | {', '.join(f'{x * 100:.2f}' for x in lever)} | "
        f"{np.linalg.norm(lever - T_BS[:3, 3]) * 100:.2f} | {tp['value'][0] * 1e3:.1f} |",
        *[f"| {k_a:g} | {c:.3f} | {rr * 1e3:.2f} | {ri * 1e3:.2f} | {', '.join(f'{x * 100:.2f}' for x in la)} | "
          f"{err * 100:.2f} | {t_p * 1e3:.1f} |" for k_a, c, rr, ri, la, err, t_p in scaled],
        "",
        f"Chosen: k_a = {CHOSEN_IMU_SCALE[1]:g} (§4 and the reading below): χ²/dof **{s_after_s['chi2_per_dof']:.3f}**, "
        f"position residual RMS {s_after_s['residual_rms']['position'] * 100:.2f} cm, ATE {a2.rmse_m:.3f} m / "
        f"{a2.rmse_deg:.2f}°.",
        "",
        "## 3. Against the ground-truth pose, before and after",
        "",
        "| model | ATE position [m] | ATE orientation [deg] |",
        "|---|---|---|",
        f"| base | {a0.rmse_m:.3f} | {a0.rmse_deg:.2f} |",
        f"| + lever arm + time offset | {a1.rmse_m:.3f} | {a1.rmse_deg:.2f} |",
        f"| + lever arm + time offset, accel noise × {CHOSEN_IMU_SCALE[1]:g} | {a2.rmse_m:.3f} | {a2.rmse_deg:.2f} |",
        f"| + lever arm + time offset, poses in the filter's own G (the earlier, wrong comparison) | "
        f"{g1.rmse_m:.3f} | {g1.rmse_deg:.2f} |",
        f"| + lever arm + time offset, after the first 40 s (rest + convergence) | {late_m:.3f} | {late_deg:.2f} |",
        "",
        "The poses are compared in the Leica's world W, each step's pose mapped with the T_WG estimated at "
        "that step (`EstimatorResult.world_trajectory`). The filter's own G is anchored only by its prior: "
        f"its yaw against W moved by {np.ptp(after.result.extra['position_frame_per_step'][:, 0]):.2f} rad over "
        "the run, so the poses recorded in G(k) do not share one frame and no single position-and-yaw "
        "alignment can map them onto the ground truth.",
        "",
        "![errors](real_mh01_errors.png)",
        "",
        f"![position residuals]({figs['position_residuals']})",
        "",
        "## 4. The real IMU: whitened IMU residuals against the ground truth over the run",
        "",
        "Inside the filter the IMU term's residual is ≈ 0 by construction without a camera (RMS at the updated "
        "state, σ units: " + ", ".join(f"{k} {v:.2f}" for k, v in imu_rms.items()) + "; figure at the end of this "
        "section): it is the only constraint between consecutive poses. So the same term "
        "(`factors.imu_term.preintegrate`, `imu_residual`, `whiten`: the estimators' code) is evaluated at the "
        "ground-truth states instead (`rvio2_gtsam/diagnosis/imu_truth.py`): the run (from "
        f"{args.start:g} s, rest included, to the end) cut into intervals of T = "
        + ", ".join(f"{T * 1000:.0f}" for T in IMU_TS) + " ms ending on IMU stamps; poses from a cubic spline "
        "(positions) and scipy's RotationSpline through `groundtruth_pose.txt`, velocity = the position "
        "spline's derivative (the file has no velocities); biases estimated from the same data: weighted "
        "least squares on the 0.5 s intervals, piecewise linear in time with knots every 20 s, jointly with the "
        "tilt of the ground truth's world against gravity (2 angles), every interval re-preintegrated at the "
        "fit; whitened by the preintegrated covariance of imu0/sensor.yaml's densities. Fitted biases "
        f"(first knot): b_g {np.round(ivt['real']['coef'][0, :3], 4).tolist()} rad/s, b_a "
        f"{np.round(ivt['real']['coef'][0, 3:], 3).tolist()} m/s²; tilt {np.round(ivt['real']['tilt'] * 1e3, 2).tolist()} mrad. "
        "`simulated`: an IMU written on the same spline at the same stamps with sensor.yaml's white noise "
        "and the fitted biases, evaluated the same way (its truth is exact: what the method itself gives).",
        "",
        "Marginal χ²/dof per block (3 dof per interval; 1 = as imu0/sensor.yaml says), whitened RMS of the "
        "9-residual in brackets:",
        "",
        "| T [ms] | intervals | rotation | position | velocity | all 9 | simulated: rotation | position | velocity |",
        "|---|---|---|---|---|---|---|---|---|",
        *[f"| {T * 1000:.0f} | {len(ivt['real']['runs'][T].t_ns)} | "
          + " | ".join(f"{ivt['real']['runs'][T].chi2_per_dof()[b]:.2f}" for b in ("rotation", "position", "velocity"))
          + f" | {ivt['real']['runs'][T].chi2_per_dof()['all']:.1f} ({np.sqrt(ivt['real']['runs'][T].chi2_per_dof()['all']):.1f}) | "
          + " | ".join(f"{ivt['simulated']['runs'][T].chi2_per_dof()[b]:.2f}" for b in ("rotation", "position", "velocity"))
          + " |" for T in IMU_TS],
        "",
        "![imu vs ground truth](real_mh01_imu_vs_groundtruth.png)",
        "",
        f"![imu residuals]({figs['imu_residuals_time']})",
        "",
        "## 5. The IMU's intrinsic effects on this motion (diagnosis with the position effects in the model)",
        "",
        f"consistent: **{js1['consistent']}**, χ²/dof {js1['chi2_per_dof']:.3f}.",
        "",
        *diag_table(js1),
        "",
    ]
    (OUT / "real_mh01.md").write_text("\n".join(lines) + "\n")
    (OUT / "real_mh01" / "numbers.json").write_text(json.dumps({
        "base": {k: s_before[k] for k in ("chi2_per_dof", "ate_m", "ate_deg", "residual_rms")},
        "after": {k: s_after[k] for k in ("chi2_per_dof", "ate_m", "ate_deg", "residual_rms", "innovation_rms", "effects",
                                          "position_frame")},
        "lever_arm_error_m": (lever - T_BS[:3, 3]).tolist(), "imu_whitened_rms": imu_rms,
        "imu_vs_groundtruth": {lab: {f"{T:g}": ivt[lab]["runs"][T].chi2_per_dof() for T in IMU_TS} for lab in ivt},
        "accel_noise_scale_sweep": [{"k_a": k, "chi2_per_dof": c, "residual_rms": rr, "lever_arm_error_m": e}
                                    for k, c, rr, _, _, e, _ in scaled],
        "chosen_imu_noise_scale": list(CHOSEN_IMU_SCALE),
        "after_scaled": {k: s_after_s[k] for k in ("chi2_per_dof", "ate_m", "ate_deg", "residual_rms", "effects")},
        "sigma_sweep": [{"sigma": s, "chi2_per_dof": c, "residual_rms": rr} for s, c, rr, *_ in sweep]}, indent=1))
    print(f"wrote {OUT / 'real_mh01.md'}")


if __name__ == "__main__":
    main()
