"""Rolling shutter in the estimators: with a readout time every observation's pose lies between
its frame and the next (CONVENTIONS §2), so tracks are processed one image after their last
observation (estimator/schedule.py) and no observation is extrapolated."""
from __future__ import annotations

import numpy as np

from rvio2_gtsam.diagnosis.recording import fit
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.schedule import landmark_schedule, rolling_shutter_delay
from rvio2_gtsam.sim.simulate import SimConfig, simulate


def test_delayed_schedule_extends_every_chain_by_one_image_and_fits_the_window():
    ds = simulate(SimConfig(duration=3.0, seed=1)).dataset
    window = 10
    plain = landmark_schedule(ds.tracks, ds.images, window)
    delayed = landmark_schedule(ds.tracks, ds.images, window, delay=1)
    for k, tracks in delayed.items():
        for t in tracks:
            assert t.chain[-1] == k == t.images[-1] + 1 and t.chain[0] == t.images[0]
            assert len(t.chain) <= window and np.all(np.diff(t.images) == 1)
    for k, tracks in plain.items():
        assert all(t.chain[-1] == k == t.images[-1] for t in tracks)
    covered = {(t.feature_id, int(i)) for ts in delayed.values() for t in ts for i in t.images}
    last = len(ds.images) - 1
    index = np.searchsorted(ds.images.t_ns, ds.tracks.t_ns)
    ends = {f: index[ds.tracks.feature_id == f].max() for f in np.unique(ds.tracks.feature_id)}
    # every observation is used, except those of the tracks still alive at the last image
    expected = {(int(f), int(i)) for f, i in zip(ds.tracks.feature_id, index) if ends[f] < last}
    assert expected <= covered


def test_rolling_shutter_model_fits_rolling_shutter_data():
    sim = simulate(SimConfig(duration=8.0, seed=0, effects={"rolling_shutter": [0.03]}))
    model = model_for(sim.dataset, ("rolling_shutter",), {"rolling_shutter": np.array([0.03])})
    assert rolling_shutter_delay(model) == 1 and rolling_shutter_delay(model_for(sim.dataset)) == 0
    f = fit(sim.dataset, model)
    # extrapolating the newest frame's row motion gave 1.114 here
    assert 0.95 < f.chi2_per_dof_ungated < 1.06
    est, sig = f.result.effects["rolling_shutter"][-1, 0], f.result.effect_sigmas["rolling_shutter"][-1, 0]
    assert abs(est - 0.03) < 3 * sig
