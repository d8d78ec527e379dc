"""The EqVIO baseline (GTSAM's C++ EqVIOFilter driven as EqVIOFilterExample) on the wheel's 30 s of EuRoC V1_01."""
import numpy as np
import pytest

eqvio_binding = pytest.importorskip("gtsam_unstable", reason="gtsam_unstable (EqVIOFilter) is not installed")
if not hasattr(eqvio_binding, "eqvio"):
    pytest.skip("this gtsam_unstable has no eqvio module (needs gtsam 4.3)", allow_module_level=True)

from rvio2_gtsam.baseline.eqvio import _holds, filter_params, position_ate, run_eqvio  # noqa: E402
from rvio2_gtsam.errors import DataError  # noqa: E402
from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv  # noqa: E402

ATE_BOUND_M = 0.05  # NOTES: 2.9 cm measured; the pixel outlier threshold instead diverges (hundreds of m)


@pytest.fixture(scope="module")
def rec():
    try:
        return read_eqvio_csv()
    except DataError as err:
        pytest.skip(f"no EqVIO replay file in this gtsam: {err}")


@pytest.fixture(scope="module")
def result(rec):
    return run_eqvio(rec)


def test_eqvio_tracks_v101_within_bound(rec, result):
    assert result.frames == len(rec.frames_t)
    assert result.skipped_frames == 1 and result.updates == result.frames - 1  # frame 0 precedes the first IMU row
    assert np.array_equal(result.frame_index, np.arange(1, result.frames))
    assert np.all(np.isfinite(result.p)) and np.all(np.isfinite(result.v))
    assert np.array_equal(result.t_ns, eqvio_dataset(rec, groundtruth=False).images.t_ns[result.frame_index])
    assert np.all(result.ms_per_frame > 0)
    a = position_ate(result.t_ns, result.p)
    assert len(a.t_ns) == result.updates  # every estimate lies inside the packaged ground truth
    assert a.rmse_m < ATE_BOUND_M, f"EqVIO position ATE {a.rmse_m:.3f} m"


def test_params_take_the_normalized_outlier_threshold(rec):
    params = filter_params(rec.meta)
    assert params.outlierThresholdAbs == pytest.approx(float(rec.meta["eqf.outlier_threshold_abs_norm"]))
    assert params.inputNoise[3, 3] == pytest.approx(float(rec.meta["eqf.input_var_acc"]))


def test_holds_follow_the_example():
    # samples at 0, 1, 2; filter at 0.5, frame at 2: hold sample 0 for 0.5 s, sample 1 for 1 s; keep sample 1 on
    holds, total, trim = _holds([0.0, 1.0, 2.0], 0.5, 2.0)
    assert holds == [(0, 0.5), (1, 1.0)] and total == 1.5 and trim == 1
    assert _holds([0.0], 1.0, 1.0) == ([], 0.0, 0)
