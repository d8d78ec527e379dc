"""Real camera + IMU data: EuRoC V1_01_easy, first 30 s (gtsam's eqvio_processed_30s.csv: the real
ADIS16448 IMU and EqVIO's tracks on the real images), every estimator in one run, with the defaults of
``rvio2 run`` (noise measured: estimator/noise.py; rest initialization; zero-velocity at rest).

    python benchmarks/real_v101.py [--out docs/results/real_v101.md]

Rows: square-root filter, EKF, oracle smoother (this project), GTSAM's EqVIO (C++, driven as
GTSAM's EqVIOFilterExample, rvio2_gtsam/baseline/eqvio.py) and the world-centric GTSAM baseline
(ImuFactor + smart factors, ISAM2; rvio2_gtsam/baseline/worldcentric.py) fed the same noise levels.
ATE after position-and-yaw alignment to the V1_01 ground truth (EqVIO outputs positions only: its
ATE is on positions, the alignment the same); ms per frame measured in this run, same machine.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvio2_gtsam.baseline.eqvio import position_ate, run_eqvio  # noqa: E402
from rvio2_gtsam.estimator.model import model_for  # noqa: E402
from rvio2_gtsam.estimator.noise import noise_model  # noqa: E402
from rvio2_gtsam.estimator.run import run_estimator, summary_json  # noqa: E402
from rvio2_gtsam.io import read_dataset  # noqa: E402
from rvio2_gtsam.io.eqvio import import_eqvio, read_eqvio_csv  # noqa: E402
from rvio2_gtsam.studies.report import write_report  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("docs/results/real_v101.md"))
    ap.add_argument("--skip", action="append", default=[], help="rows to leave out (filter, ekf, smoother, eqvio, worldcentric)")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        import_eqvio(Path(tmp) / "v101")
        ds = read_dataset(Path(tmp) / "v101")
        t0 = time.perf_counter()
        model, noise = noise_model(ds, model_for(ds))
        t_noise = time.perf_counter() - t0
        for name in ("filter", "ekf", "smoother"):
            if name in args.skip:
                continue
            t0 = time.perf_counter()
            res = run_estimator(name, ds, model)
            s = summary_json(res, ds)
            rows.append((name, s["ate_m"], s["ate_deg"], s["chi2_per_dof"], s["ms_per_step"],
                         f"gated {s['skipped'].get('chi2_gate', 0)}, robust {s['skipped'].get('robust_outlier', 0)}, "
                         f"trimmed ends {s['skipped'].get('track_end_outlier', 0)}, ZUPT steps {s.get('zero_velocity_steps', 0)}",
                         time.perf_counter() - t0))
        if "eqvio" not in args.skip:
            t0 = time.perf_counter()
            eq = run_eqvio(read_eqvio_csv())
            a = position_ate(eq.t_ns, eq.p, ds.groundtruth)
            rows.append(("EqVIO (gtsam_unstable, C++)", a.rmse_m, None, None, float(np.mean(eq.ms_per_frame)),
                         f"{eq.frames} frames, positions only", time.perf_counter() - t0))
        if "worldcentric" not in args.skip:
            from rvio2_gtsam.baseline.worldcentric import run_worldcentric
            from rvio2_gtsam.evaluation.metrics import ate
            from rvio2_gtsam.evaluation.trajectory import interpolate
            from rvio2_gtsam.types import GroundTruth

            cam = replace(ds.camera_sensor, pixel_noise=model.pixel_noise)
            imu = replace(ds.imu_sensor, gyroscope_noise_density=model.imu_noise.gyro_noise_density,
                          accelerometer_noise_density=model.imu_noise.accel_noise_density)
            t0 = time.perf_counter()
            try:
                wc = run_worldcentric(replace(ds, camera_sensor=cam, imu_sensor=imu), init="rest")
                traj = GroundTruth(wc.t_ns, wc.p, wc.q_wxyz)
                a = ate(traj, interpolate(ds.groundtruth, wc.t_ns), alignment="posyaw", max_diff_ns=0)
                rows.append(("world-centric GTSAM (ISAM2, smart factors)", a.rmse_m, a.rmse_deg, None, wc.ms_per_step,
                             f"{wc.n_landmarks_used} smart factors", time.perf_counter() - t0))
            except Exception as err:  # noqa: BLE001  (reported, not hidden)
                rows.append(("world-centric GTSAM (ISAM2, smart factors)", None, None, None, None,
                             "failed (GTSAM's ISAM2, not ours): " + " ".join(str(err).split())[:95], time.perf_counter() - t0))
    f = lambda x, d=3: "–" if x is None else f"{x:.{d}g}"  # noqa: E731
    px, imu = noise["pixel"], noise["imu"]
    lines = ["# Real camera + IMU: EuRoC V1_01_easy, first 30 s (gtsam's eqvio_processed_30s.csv)", "",
             f"Command: `python benchmarks/real_v101.py` (one run, 2-core machine). Noise used by every row "
             f"(measured in {t_noise:.0f} s, estimator/noise.py): pixel σ {px['sigma_px']} px "
             f"(beyond 3σ: {100 * px['outlier_fraction']:.1f} % of pixel residuals, {100 * px['tail_fraction']:.1f} % of "
             f"whitened landmark innovations; Gaussian 0.27 %); IMU at rest: gyro {imu.get('gyro_density')} rad/s/√Hz, "
             f"accel {imu.get('accel_density')} m/s²/√Hz, scales applied {imu.get('scale_applied')}.", "",
             "| estimator | ATE [m] | ATE [deg] | χ²/dof | ms/frame | notes | wall [s] |", "|---|---|---|---|---|---|---|"]
    for name, am, ad, c, ms, note, wall in rows:
        lines.append(f"| {name} | {f(am)} | {f(ad)} | {f(c)} | {f(ms)} | {note} | {wall:.0f} |")
    lines += ["", "ATE: position-and-yaw alignment over every estimated frame; χ²/dof of the accepted camera terms."]
    write_report(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
