"""The OpenCV front end (rvio2_gtsam.frontend): sub-pixel accuracy on known shifts, ids and the length cap,
RANSAC against an inconsistently moving patch, missing images, and the real EuRoC V1_01 images at rest."""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

from rvio2_gtsam.errors import DataError
from rvio2_gtsam.frontend import TrackerParams, track_images

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "euroc_v101_start"


def texture(h, w, seed, sigma=2.5):
    """Random blobs: uniform noise on a coarse grid, upsampled and blurred (cv2)."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (h // 6 + 2, w // 6 + 2)).astype(np.float32)
    img = cv2.resize(coarse, (w + 12, h + 12), interpolation=cv2.INTER_CUBIC)[6:6 + h, 6:6 + w]
    img = cv2.GaussianBlur(img, (0, 0), sigma)
    return cv2.normalize(img, None, 10, 245, cv2.NORM_MINMAX)


def shifted(img, dx, dy):
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def by_id(tracks):
    out = {}
    for t, i, uv in zip(tracks.t_ns, tracks.feature_id, tracks.uv):
        out.setdefault(int(i), []).append((int(t), uv))
    return out


T = [int(1e9) + k * 50_000_000 for k in range(6)]
SHIFT = np.array([0.37, -0.23])


@pytest.fixture(scope="module")
def shifted_frames():
    base = texture(360, 480, seed=1)
    return [(T[k], np.clip(shifted(base, *(k * SHIFT)), 0, 255).astype(np.uint8)) for k in range(6)]


def test_subpixel_shift_ids_persist(shifted_frames):
    tracks = track_images(shifted_frames, None)
    per = by_id(tracks)
    first = set(tracks.feature_id[tracks.t_ns == T[0]].tolist())
    last = set(tracks.feature_id[tracks.t_ns == T[-1]].tolist())
    assert len(first) >= 100
    assert len(first & last) >= 0.9 * len(first)  # ids persist through the 6 frames
    steps = []
    for obs in per.values():
        ts = np.array([o[0] for o in obs])
        uv = np.array([o[1] for o in obs])
        k = np.round((ts - T[0]) / 50e6).astype(int)
        assert np.all(np.diff(k) == 1)  # consecutive images, no gaps
        steps.append(np.diff(uv, axis=0) / np.diff(k)[:, None])
    steps = np.vstack(steps)
    err = np.linalg.norm(steps - SHIFT, axis=1)
    assert np.median(err) < 0.03
    assert err.max() < 0.1, err.max()
    assert np.all(np.isin(tracks.t_ns, T))


def test_length_cap_splits_tracks(shifted_frames):
    tracks = track_images(shifted_frames, None, params=TrackerParams(max_track_length=4))
    per = by_id(tracks)
    lengths = np.array([len(v) for v in per.values()])
    assert lengths.max() == 4
    first_seen = {i: v[0][0] for i, v in per.items()}
    old = [i for i, t in first_seen.items() if t <= T[3]]
    new = [i for i, t in first_seen.items() if t == T[4]]
    assert new and min(new) > max(old)  # new tracks get new ids: ids are never reused
    capped = {i for i, v in per.items() if len(v) == 4 and v[-1][0] == T[3]}
    assert len(capped) >= 100
    # the capped corners are detected again in the next image (new ids, same place up to the shift)
    end_uv = np.array([per[i][-1][1] for i in capped]) + SHIFT
    new_uv = tracks.uv[tracks.t_ns == T[4]]
    d = np.linalg.norm(end_uv[:, None, :] - new_uv[None, :, :], axis=2).min(axis=1)
    assert np.mean(d < 1.0) > 0.6


def layered_frames():
    """Three layers at different depths under a sideways camera translation: background moving (4, 0) px
    per image, two nearer patches (8, 0) and (12, 0), so that no plane dominates (a dominant plane makes the
    fundamental matrix degenerate); and one patch moving (0, 8), which no camera motion explains. (With
    displacements of 1-3 px, a 1 px epipolar threshold cannot tell any motion from any other.)"""
    h, w = 360, 480
    bg = texture(h, w, seed=2)
    layers = [(texture(h, w, seed=3), (20, 20, 180, 140), (8.0, 0.0)),
              (texture(h, w, seed=4), (20, 190, 160, 150), (12.0, 0.0)),
              (texture(h, w, seed=5), (330, 30, 90, 90), (0.0, 8.0))]
    frames = []
    for k in range(6):
        img = shifted(bg, k * 1.0, 0.0)
        for tex, (x, y, pw, ph), (sx, sy) in layers:
            m = np.zeros((h, w), np.float32)
            m[y:y + ph, x:x + pw] = 1.0
            mk, tk = shifted(m, k * sx, k * sy), shifted(tex, k * sx, k * sy)
            img = mk * tk + (1 - mk) * img
        frames.append((T[k], np.clip(img, 0, 255).astype(np.uint8)))
    x, y, pw, ph = layers[2][1]
    inside = lambda k, uv, m=12: ((uv[:, 0] > x + m) & (uv[:, 0] < x + pw - m)  # noqa: E731
                                  & (uv[:, 1] > y + 8 * k + m) & (uv[:, 1] < y + ph + 8 * k - m))
    return frames, inside


def test_ransac_drops_patch_moving_differently():
    frames, inside = layered_frames()

    def outlier_obs(tracks):
        k = np.round((tracks.t_ns - T[0]) / 50e6).astype(int)
        return int(sum(inside(kk, tracks.uv[k == kk]).sum() for kk in range(6)))

    dense = dict(max_features=450, min_distance=10.0)  # more corners in the small patch
    without = track_images(frames, None, params=TrackerParams(ransac_threshold_px=None, **dense))
    assert outlier_obs(without) >= 40  # KLT alone follows the patch: it is a trackable, consistent motion
    tracks = track_images(frames, None, params=TrackerParams(**dense))
    assert outlier_obs(tracks) == 0  # RANSAC removes every track of the patch after its first step
    assert len(np.unique(tracks.feature_id)) >= 50
    assert np.count_nonzero(tracks.t_ns == T[-1]) >= 0.6 * np.count_nonzero(without.t_ns == T[-1])


def test_missing_image_is_a_data_error(tmp_path, shifted_frames):
    good = tmp_path / "a.png"
    cv2.imwrite(str(good), shifted_frames[0][1])
    missing = tmp_path / "b.png"
    with pytest.raises(DataError, match="b.png"):
        track_images([(T[0], good), (T[1], missing)], None)


def test_cli_track(tmp_path, shifted_frames):
    from rvio2_gtsam.cli import track_cmd
    from rvio2_gtsam.io import read_dataset, write_dataset
    from rvio2_gtsam.types import CameraSensor, Dataset, ImageStamps, ImuSamples, ImuSensor

    t_imu = np.arange(T[0] - 100_000_000, T[-1] + 100_000_000, 5_000_000, dtype=np.int64)
    imu = ImuSamples(t_imu, np.zeros((len(t_imu), 3)), np.tile([0, 0, 9.81], (len(t_imu), 1)))
    cam = CameraSensor(np.eye(4), 20.0, (480, 360), np.array([400.0, 400.0, 240.0, 180.0]),
                       "radial-tangential", np.zeros(4))
    names = [f"{t}.png" for t in T]
    ds = Dataset(tmp_path / "d", imu, ImuSensor(), cam, ImageStamps(np.array(T, np.int64), names))
    write_dataset(tmp_path / "d", ds)
    (tmp_path / "d" / "mav0" / "cam0" / "data").mkdir(parents=True)
    for name, (_, img) in zip(names, shifted_frames):
        cv2.imwrite(str(tmp_path / "d" / "mav0" / "cam0" / "data" / name), img)

    parser = argparse.ArgumentParser()
    track_cmd.add_parser(parser.add_subparsers(dest="command"))
    assert track_cmd.run(parser.parse_args(["track", str(tmp_path / "d"), "--out", str(tmp_path / "o")])) == 0
    out = read_dataset(tmp_path / "o")
    assert out.tracks is not None and len(np.unique(out.tracks.t_ns)) == 6
    assert not (tmp_path / "o" / "mav0" / "cam0" / "data").exists()  # images are not copied
    assert not (tmp_path / "d" / "mav0" / "cam0" / "tracks.csv").exists()

    (tmp_path / "d" / "mav0" / "cam0" / "data" / names[3]).unlink()
    with pytest.raises(DataError, match=names[3]):
        track_cmd.run(parser.parse_args(["track", str(tmp_path / "d"), "--out", str(tmp_path / "o2")]))
    assert not (tmp_path / "o2").exists()


@pytest.mark.skipif(not (REAL / "mav0" / "cam0" / "data").is_dir(),
                    reason=f"real EuRoC V1_01 images not found at {REAL} (../shared/data is not in a fresh clone)")
def test_real_v101_images_at_rest():
    from rvio2_gtsam.io import read_camera_sensor, read_image_stamps

    cam0 = REAL / "mav0" / "cam0"
    camera = read_camera_sensor(cam0 / "sensor.yaml")
    stamps = read_image_stamps(cam0 / "data.csv")
    images = [(t, cam0 / "data" / f) for t, f in zip(stamps.t_ns[:20], stamps.filenames[:20])]
    tracks = track_images(images, camera)
    per_image = np.array([np.count_nonzero(tracks.t_ns == t) for t, _ in images])
    assert per_image.min() >= 100, per_image
    jitter = []
    for obs in by_id(tracks).values():
        if len(obs) >= 5:
            uv = np.array([o[1] for o in obs])
            jitter.append(np.sqrt(np.mean(np.sum((uv - uv.mean(axis=0)) ** 2, axis=1))))
    assert len(jitter) >= 100
    assert np.median(jitter) < 0.5, np.median(jitter)
    w, h = camera.resolution
    assert np.all((tracks.uv >= 0) & (tracks.uv <= [w - 1, h - 1]))  # raw pixels inside the image


def test_gyro_prediction_follows_a_fast_rotation():
    """A pure camera pan of 6° per image (~42 px of image motion, beyond KLT's reach from the old position):
    with the gyro, KLT starts at the rotated position and the tracks follow the true image motion."""
    from rvio2_gtsam.types import CameraSensor

    h, w = 360, 480
    f, cu, cv = 400.0, 240.0, 180.0
    K = np.array([[f, 0, cu], [0, f, cv], [0, 0, 1.0]])
    cam = CameraSensor(np.eye(4), 20.0, (w, h), np.array([f, f, cu, cv]), "radial-tangential", np.zeros(4))
    omega = np.array([0.0, np.deg2rad(6.0) / 0.05, 0.0])  # rad/s about the camera's y axis (= IMU frame)
    base = texture(h, w, seed=7)
    frames, Hs = [], []
    for k in range(4):
        R, _ = cv2.Rodrigues(omega * 0.05 * k)
        H = K @ R.T @ np.linalg.inv(K)  # pixel of frame 0 -> pixel of frame k (pure rotation)
        Hs.append(H)
        frames.append((T[k], np.clip(cv2.warpPerspective(base, H, (w, h), flags=cv2.INTER_LINEAR), 0, 255)
                       .astype(np.uint8)))
    t_imu = np.arange(T[0] - 50_000_000, T[-1] + 50_000_000, 5_000_000, dtype=np.int64)
    gyro = (t_imu, np.tile(omega, (len(t_imu), 1)))

    def followed(tracks):
        errs = []
        for obs in by_id(tracks).values():
            if obs[0][0] == T[0]:
                p0 = np.append(obs[0][1], 1.0)
                for t, uv in obs[1:]:
                    q = Hs[T.index(t)] @ p0
                    errs.append(np.linalg.norm(uv - q[:2] / q[2]))
        return np.array(errs)

    with_gyro = followed(track_images(frames, cam, gyro=gyro))
    without = followed(track_images(frames, cam))
    assert len(with_gyro) >= 250 and len(with_gyro) >= 5 * len(without)
    assert np.median(with_gyro) < 0.3 and np.percentile(with_gyro, 95) < 1.0
