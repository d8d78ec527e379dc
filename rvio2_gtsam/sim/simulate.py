"""``rvio2 simulate``: a data set in the layout of CONVENTIONS §4 whose truth is known, with any
effect of §5 hidden in it (the sensor.yaml files keep the nominal calibration; ``truth.json``
holds every true value)."""
from __future__ import annotations

from ..errors import UsageError

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from factors.calibration import RADTAN, Calibration
from factors.effects import EFFECTS, apply_effects, get_effect

from .. import __version__
from ..calibration import camera_sensor_from_calibration
from ..types import Dataset, GroundTruth, ImageStamps, Tracks
from . import defaults
from .camera import CameraSimulator
from .imu import simulate_imu
from .render import Renderer, RenderParams
from .room import textured_room
from .scene import room_landmarks
from .tracks import KltLikeTracker
from .trajectory import Trajectory, load_trajectory


@dataclass
class SimConfig:
    """What to simulate; defaults are EuRoC-like (sim.defaults)."""

    trajectory: str = "handheld"
    duration: float | None = 60.0
    seed: int = 0
    effects: dict[str, list[float]] = field(default_factory=dict)
    features: int = defaults.FEATURES
    pixel_noise: float = defaults.PIXEL_NOISE_PX
    mean_track_length: float = defaults.MEAN_TRACK_LENGTH
    distortion_model: str = RADTAN
    imu_rate_hz: float = defaults.IMU_RATE_HZ
    camera_rate_hz: float = defaults.CAMERA_RATE_HZ
    progress: bool = False
    render: RenderParams | None = None  # images of a textured room instead of landmark tracks
    image_scale: float = 1.0  # camera resolution and intrinsics × this (small images for tests)
    sensors: tuple[str, ...] = ()  # plugin sensors to simulate besides IMU and camera (names or folders: "baro0")
    walks: dict[str, float] = field(default_factory=dict)  # effect -> random-walk density [unit/√s] (drifting)
    drifts: dict[str, float] = field(default_factory=dict)  # effect -> linear drift rate [unit/s] (e.g. a clock's ppm)


@dataclass
class Simulation:
    """The simulated data set plus its truth."""

    dataset: Dataset
    nominal: Calibration
    truth: Calibration
    trajectory: Trajectory
    landmarks: np.ndarray
    landmark_of_feature: dict[int, int]
    config: SimConfig
    t0_ns: int
    renderer: Renderer | None = None  # set when config.render: the images' source
    sensor_truth: dict = field(default_factory=dict)  # plugin sensor -> what its simulator reports (truth.json)
    run: object = None  # sim.sensors.SimulatedRun: the truth the sensors measured (drifting effects' variation)

    def image(self, k: int) -> np.ndarray:
        """The rendered 8-bit image k (deterministic: its noise is seeded by (seed, k))."""
        t_rel = (int(self.dataset.images.t_ns[k]) - self.t0_ns) * 1e-9
        return self.renderer.render(t_rel, np.random.default_rng([self.config.seed, k]))


def _validated_effects(effects: dict, nominal: Calibration) -> dict[str, np.ndarray]:
    out = {}
    for name, value in effects.items():
        effect = get_effect(name)  # UnknownEffect on a bad name
        effect.applied(nominal, nominal, value)  # ValueError on a bad size or model
        out[name] = np.asarray(value, dtype=float)
    return out


def simulate(config: SimConfig) -> Simulation:
    """Run the simulator (deterministic given ``config.seed``)."""
    rng = np.random.default_rng(config.seed)
    nominal = defaults.scaled_camera(defaults.nominal_calibration(config.distortion_model), config.image_scale)
    hidden = _validated_effects(config.effects, nominal)
    truth = apply_effects(nominal, hidden)
    traj = load_trajectory(config.trajectory, config.duration, nominal.R_IC)
    t0 = defaults.T0_NS
    run = _simulated_run(config, traj, t0, truth)

    imu_sensor = defaults.euroc_imu_sensor()
    imu_sensor.rate_hz = config.imu_rate_hz
    step_ns = int(round(1e9 / config.imu_rate_hz))
    imu_t_ns = t0 + step_ns * np.arange(int(traj.duration * 1e9) // step_ns + 1, dtype=np.int64)
    b_g0 = rng.normal(0.0, defaults.INITIAL_GYRO_BIAS_SIGMA, 3)
    b_a0 = rng.normal(0.0, defaults.INITIAL_ACCEL_BIAS_SIGMA, 3)
    imu, b_g, b_a = simulate_imu(traj, truth, imu_sensor, imu_t_ns, t0, b_g0, b_a0, rng)

    # images: exposure (IMU time t_cam + t_d + row time) must stay inside the trajectory
    cam_step_ns = int(round(1e9 / config.camera_rate_hz))
    first = max(0.05, 0.05 - truth.t_d)
    last = traj.duration - 0.05 - max(truth.t_d, 0.0) - max(truth.t_r, 0.0)
    cam_rel_ns = int(first * 1e9) + cam_step_ns * np.arange(int((last - first) * 1e9) // cam_step_ns + 1, dtype=np.int64)
    cam_t_ns = t0 + cam_rel_ns
    if run.drifts("time_offset"):  # a drifting camera clock: image k is exposed at IMU time stamp_k + t_d + δ(t)
        if config.render is not None:
            raise UsageError("a drifting time_offset is simulated with feature tracks only (not with --images)")
        cam_t_ns = cam_t_ns - np.round(run.variation("time_offset", cam_rel_ns * 1e-9)[:, 0] * 1e9).astype(np.int64)
        if np.any(np.diff(cam_t_ns) <= 0):
            raise UsageError("the drifting time_offset makes the image stamps non-increasing: lower its walk or drift")

    if config.render is not None:
        return _with_sensors(_rendered(config, nominal, truth, traj, imu, b_g, b_a, imu_sensor, imu_t_ns, cam_t_ns,
                                       t0, rng), run)
    landmarks = room_landmarks(traj.position(np.linspace(0, traj.duration, 200)), rng)
    camera = CameraSimulator(traj, truth, landmarks)
    tracker = KltLikeTracker(truth.camera.width, truth.camera.height, config.features,
                             config.mean_track_length, rng)
    rows_t, rows_f, rows_uv, landmark_of_feature = [], [], [], {}
    for t_ns, t_rel_ns in tqdm(list(zip(cam_t_ns, cam_rel_ns)), desc="simulate", unit="img",
                               disable=None if config.progress else True):  # None: only on a terminal
        idx, uv = camera.observe(t_rel_ns * 1e-9)
        fid, lm = tracker.step(idx, uv)
        where = {int(l): i for i, l in enumerate(idx)}
        uv_seen = uv[[where[int(l)] for l in lm]] if len(lm) else np.zeros((0, 2))
        uv_seen = uv_seen + config.pixel_noise * rng.standard_normal(uv_seen.shape)
        rows_t.append(np.full(len(fid), t_ns, dtype=np.int64))
        rows_f.append(fid)
        rows_uv.append(uv_seen)
        landmark_of_feature.update(zip(fid.tolist(), lm.tolist()))

    gt = _groundtruth(traj, imu_t_ns, t0, b_g, b_a)
    dataset = Dataset(
        root=Path("."), imu=imu, imu_sensor=imu_sensor,
        camera_sensor=camera_sensor_from_calibration(nominal, config.camera_rate_hz, config.pixel_noise),
        images=ImageStamps(t_ns=cam_t_ns, filenames=[f"{t}.png" for t in cam_t_ns]),
        tracks=Tracks(t_ns=np.concatenate(rows_t), feature_id=np.concatenate(rows_f),
                      uv=np.concatenate(rows_uv)),
        groundtruth=gt,
    )
    return _with_sensors(Simulation(dataset, nominal, truth, traj, landmarks, landmark_of_feature, config, t0), run)


def _simulated_run(config: SimConfig, traj, t0: int, truth: Calibration):
    """The truth the sensors measure, after checking the sensors and the drifting effects: each drifting
    effect must be one the simulator can make drift (the camera's time_offset, or an effect of a
    simulated plugin sensor that declares it in ``drifting_in_simulator``)."""
    from ..sensors import AIDING_SENSORS, AidingSensor, get_sensor
    from .sensors import SimulatedRun

    sensors = [get_sensor(name) for name in config.sensors]  # UnknownSensor naming the known ones
    for sensor, name in zip(sensors, config.sensors):
        if not isinstance(sensor, AidingSensor):
            raise UsageError(f"--sensor {name}: the camera is always simulated; the other sensors: "
                             + ", ".join(f"{s.name} ({s.folder})" for s in AIDING_SENSORS))
    can_drift = {"time_offset"} | {e for s in sensors for e in s.drifting_in_simulator}
    for kind, table in (("random-walk density", config.walks), ("drift rate", config.drifts)):
        for name, value in table.items():
            get_effect(name)  # UnknownEffect on a bad name
            if not np.isfinite(value) or (kind.startswith("random") and value < 0):
                raise UsageError(f"{kind} of {name} must be finite{' and ≥ 0' if kind.startswith('random') else ''}, got {value}")
            if name not in can_drift:
                raise UsageError(f"the simulator makes these effects drift: {', '.join(sorted(can_drift))} "
                                 f"(with the sensors asked for), not {name}")
    return SimulatedRun(traj, t0, truth, dict(config.walks), dict(config.drifts), config.seed)


def _with_sensors(sim: Simulation, run) -> Simulation:
    """The plugin sensors of ``config.sensors`` added (each with its own random stream, so that adding
    a sensor leaves the IMU and camera data unchanged)."""
    from ..sensors import get_sensor

    cfg = sim.config
    sim.run = run
    for i, name in enumerate(cfg.sensors):
        sensor = get_sensor(name)
        rec, info = sensor.simulate(run, np.random.default_rng([cfg.seed, 1000 + i]))
        sim.dataset.aiding[sensor.name] = rec
        sim.sensor_truth[sensor.name] = info
    return sim


def _groundtruth(traj: Trajectory, imu_t_ns, t0, b_g, b_a) -> GroundTruth:
    t_rel = (imu_t_ns - t0) * 1e-9
    return GroundTruth(t_ns=imu_t_ns.copy(), p=traj.position(t_rel),
                       q_wxyz=traj.rotation(t_rel).as_quat(scalar_first=True),
                       v=traj.velocity(t_rel), b_w=b_g, b_a=b_a)


def _rendered(config, nominal, truth, traj, imu, b_g, b_a, imu_sensor, imu_t_ns, cam_t_ns, t0, rng) -> Simulation:
    """The data set of a rendered simulation: IMU, ground truth and image stamps; no tracks (the
    front end makes them from the images, as on a real recording). The pixel noise is not declared."""
    room = textured_room(traj.position(np.linspace(0, traj.duration, 200)), rng)
    camera_sensor = camera_sensor_from_calibration(nominal, config.camera_rate_hz, 1.0)
    camera_sensor.pixel_noise_declared = False
    dataset = Dataset(root=Path("."), imu=imu, imu_sensor=imu_sensor, camera_sensor=camera_sensor,
                      images=ImageStamps(t_ns=cam_t_ns, filenames=[f"{t}.png" for t in cam_t_ns]),
                      tracks=None, groundtruth=_groundtruth(traj, imu_t_ns, t0, b_g, b_a))
    return Simulation(dataset, nominal, truth, traj, np.zeros((0, 3)), {}, config, t0,
                      renderer=Renderer(traj, truth, room, config.render))


def _calibration_json(c: Calibration) -> dict:
    cam = c.camera
    return {
        "R_IC": c.R_IC.tolist(), "p_I_C": c.p_I_C.tolist(), "t_d": c.t_d, "t_r": c.t_r,
        "resolution": [cam.width, cam.height], "intrinsics": [cam.fu, cam.fv, cam.cu, cam.cv],
        "distortion_model": cam.distortion_model, "distortion_coefficients": cam.dist.tolist(),
        "lens_terms": {k: np.asarray(v, dtype=float).tolist() for k, v in cam.lens_terms.items()},
        "D_w": c.D_w.tolist(), "D_a": c.D_a.tolist(), "T_g": c.T_g.tolist(), "R_aI": c.R_aI.tolist(),
        "gravity": c.gravity.tolist(), "sensor_params": {k: np.asarray(v, dtype=float).tolist() if np.ndim(v) else float(v)
                                               for k, v in c.sensor_params.items()},
    }


def truth_json(sim: Simulation) -> dict:
    """Every true value of a simulation: each effect of §5 (hidden or not), the calibration, noise."""
    ds, cfg = sim.dataset, sim.config
    effects = {}
    for name, e in EFFECTS.items():
        value = e.value(sim.truth, sim.nominal)
        effects[name] = {"params": list(e.params), "units": e.units, "value": value.tolist(),
                         "nominal": e.nominal_value(sim.nominal).tolist(), "hidden": name in cfg.effects,
                         **({"walk_density": float(cfg.walks[name])} if name in cfg.walks else {}),
                         **({"drift_rate": float(cfg.drifts[name])} if name in cfg.drifts else {})}
    s = ds.imu_sensor
    return {
        "generator": f"rvio2-gtsam {__version__} simulate",
        "trajectory": cfg.trajectory, "duration_s": sim.trajectory.duration, "seed": cfg.seed,
        "t0_ns": sim.t0_ns,
        "hidden_effects": {k: np.atleast_1d(v).astype(float).tolist() for k, v in cfg.effects.items()},
        "effects": effects,
        "walks": {k: float(v) for k, v in cfg.walks.items()},  # effect -> random-walk density [unit/√s]
        "drifts": {k: float(v) for k, v in cfg.drifts.items()},  # effect -> linear drift rate [unit/s]
        "variations": _variations(sim),  # drifting effects: their true value at 10 Hz
        "sensors": sim.sensor_truth,
        "calibration": _calibration_json(sim.truth),
        "nominal_calibration": _calibration_json(sim.nominal),
        "imu_noise": {"rate_hz": s.rate_hz, "gyroscope_noise_density": s.gyroscope_noise_density,
                      "gyroscope_random_walk": s.gyroscope_random_walk,
                      "accelerometer_noise_density": s.accelerometer_noise_density,
                      "accelerometer_random_walk": s.accelerometer_random_walk},
        "pixel_noise": cfg.pixel_noise,
        "counts": {"imu_samples": len(ds.imu), "images": len(ds.images),
                   "observations": len(ds.tracks) if ds.tracks is not None else 0,
                   "features": int(len(np.unique(ds.tracks.feature_id))) if ds.tracks is not None else 0,
                   "landmarks": len(sim.landmarks)},
        "images": None if sim.renderer is None else {
            "render": dataclasses.asdict(sim.renderer.params), "image_scale": cfg.image_scale,
            "room": {"lo": sim.renderer.room.lo.tolist(), "hi": sim.renderer.room.hi.tolist(),
                     "pillars_lo": sim.renderer.room.pillars_lo.tolist(),
                     "pillars_hi": sim.renderer.room.pillars_hi.tolist(), "texture_seed": sim.renderer.room.seed}},
        "landmarks_G": sim.landmarks.tolist(),
        "landmark_of_feature": {str(k): v for k, v in sim.landmark_of_feature.items()},
    }


def _variations(sim: Simulation) -> dict:
    """``{effect: {"t_s", "value"}}``: the true value of each drifting effect every 0.1 s since t0."""
    out = {}
    names = set(sim.config.walks) | set(sim.config.drifts)
    t = np.arange(0.0, sim.trajectory.duration, 0.1)
    for name in sorted(names):
        e = get_effect(name)
        value = e.value(sim.truth, sim.nominal)[None, :] + sim.run.variation(name, t)
        out[name] = {"t_s": np.round(t, 6).tolist(), "value": value.tolist()}
    return out


def write_simulation(sim: Simulation, out_dir: Path) -> None:
    """Write the data set (§4 layout, nominal sensor.yaml) and truth.json, atomically."""
    from ..io.euroc import write_dataset
    from ..outputs import atomic_output_dir

    with atomic_output_dir(out_dir) as tmp:
        write_dataset(tmp, sim.dataset, omit=("timeshift_cam_imu", "readout_time"))  # nominal: absent
        if sim.renderer is not None:
            write_images(sim, tmp / "mav0" / "cam0" / "data")
        (tmp / "truth.json").write_text(json.dumps(truth_json(sim), indent=1))


def write_images(sim: Simulation, folder: Path, workers: int | None = None) -> None:
    """The rendered images as 8-bit PNGs ``folder/<t_ns>.png`` (EuRoC layout), rendered on a thread
    pool (numpy releases the GIL); deterministic whatever the order."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    names = sim.dataset.images.filenames

    def one(k: int) -> None:
        if not cv2.imwrite(str(folder / names[k]), sim.image(k)):
            raise OSError(f"{folder / names[k]}: could not write the image")

    n = len(names)
    with ThreadPoolExecutor(max_workers=workers or min(4, os.cpu_count() or 1)) as pool:
        list(tqdm(pool.map(one, range(n)), total=n, desc="render", unit="img",
                  disable=None if sim.config.progress else True))


def calibration_from_truth(truth: dict, key: str = "calibration") -> Calibration:
    """The true (or, with ``key="nominal_calibration"``, nominal) calibration of a truth.json."""
    from factors.calibration import CameraIntrinsics

    c = truth[key]
    cam = CameraIntrinsics(*c["resolution"], *c["intrinsics"], distortion_model=c["distortion_model"],
                           dist=np.array(c["distortion_coefficients"]))
    return Calibration(camera=cam, R_IC=np.array(c["R_IC"]), p_I_C=np.array(c["p_I_C"]), t_d=c["t_d"],
                       t_r=c["t_r"], D_w=np.array(c["D_w"]), D_a=np.array(c["D_a"]), T_g=np.array(c["T_g"]),
                       R_aI=np.array(c["R_aI"]), gravity=np.array(c["gravity"]),
                       sensor_params={k: np.array(v, dtype=float) if isinstance(v, list) else float(v)
                                      for k, v in c.get("sensor_params", {}).items()})
