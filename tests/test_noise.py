"""The measured pixel noise (estimator/noise.py) against the truth of simulated data, and the policy:
declared noise is kept, an undeclared one is measured (the contract's default 1 px is only the probe)."""
from dataclasses import replace

import pytest

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.noise import measure_pixel_noise, noise_model
from rvio2_gtsam.sim.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def sim_half_pixel():
    return simulate(SimConfig(duration=8.0, seed=1, pixel_noise=0.5)).dataset


def test_measured_pixel_noise_is_the_simulated_one(sim_half_pixel):
    r = measure_pixel_noise(sim_half_pixel, model_for(sim_half_pixel))  # probe at the declared 0.5 → max(0.5, 1)
    assert r.sigma_px == pytest.approx(0.5, rel=0.05)
    assert r.outlier_fraction < 0.01 and r.tail_fraction < 0.01  # Gaussian: 0.27 % beyond 3σ


def test_declared_noise_is_kept_undeclared_is_measured(sim_half_pixel):
    model, report = noise_model(sim_half_pixel, model_for(sim_half_pixel))
    assert report["pixel"]["source"].startswith("declared") and model.pixel_noise == 0.5
    assert report["imu"]["scale_applied"] == [1.0, 1.0]  # the simulator's rest is white noise at the declared density
    undeclared = replace(sim_half_pixel, camera_sensor=replace(sim_half_pixel.camera_sensor, pixel_noise=1.0,
                                                               pixel_noise_declared=False))
    model, report = noise_model(undeclared, model_for(undeclared))
    assert report["pixel"]["source"] == "measured" and model.pixel_noise == pytest.approx(0.5, rel=0.05)
    model, report = noise_model(sim_half_pixel, model_for(sim_half_pixel), pixel_noise=0.7)
    assert model.pixel_noise == 0.7 and report["pixel"]["source"].startswith("given")
