"""Sensors at 10 Hz: RGB camera through water, forward-looking imaging sonar, IMU, DVL, pressure.

Every noise draw comes from a generator keyed by (scenario seed, step, sensor), so an
observation depends only on the scenario, the actions and the step, never on which earlier
steps were rendered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import mujoco
import numpy as np

from aquajepa.sim import gl
from aquajepa.sim.water import jerlov_coefficients

SEABED_REFLECTIVITY = 0.5
_STREAMS = {"camera": 1, "sonar": 2, "imu": 3, "dvl": 4, "pressure": 5}
NOISE_CHUNK = 4  # sonar images per pass of Sonar.add_noise


@dataclass(frozen=True)
class SensorConfig:
    """Sensor settings. Image sizes in pixels; angles in degrees; ranges in m; noise as std."""

    image_height: int = 96
    image_width: int = 128
    camera_fovy: float = 60.0
    camera_noise: float = 0.01  # per-pixel Gaussian, fraction of full scale
    camera_exposure: float = 1.3  # fixed exposure gain on the formed image
    light_falloff_distance: float = 3.0  # m, lamp spreading (1 + (d / d0)^2)^-1
    backscatter_gain: float = 1.0
    sonar_beams: int = 96
    sonar_bins: int = 128
    sonar_elevation_rays: int = 16
    sonar_horizontal_fov: float = 130.0
    sonar_vertical_fov: float = 20.0
    sonar_tilt: float = 12.0  # degrees down
    sonar_min_range: float = 0.5
    sonar_max_range: float = 10.0
    sonar_gain: float = 1.1
    sonar_noise_multiplicative: float = 0.01
    sonar_noise_additive: float = 0.02
    sonar_speckle: float = 0.3  # share of Rayleigh speckle on returns
    sonar_full_bin_rays: float = 4.0  # taper-weighted rays of full echo that fill one bin to 1
    gyro_noise: float = 0.002  # rad/s
    accel_noise: float = 0.02  # m/s^2
    orientation_noise: float = 0.001  # rad, small-angle
    dvl_beam_angle: float = 30.0  # degrees from vertical
    dvl_max_range: float = 30.0
    dvl_noise_fraction: float = 0.005
    dvl_noise_floor: float = 0.0015  # m/s
    pressure_noise: float = 5.0  # Pa

    def __post_init__(self) -> None:
        for name in ("image_height", "image_width", "sonar_beams", "sonar_bins", "sonar_elevation_rays"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 4:
                raise ValueError(f"{name}: must be an integer >= 4, got {value!r}")
        if not 0 < self.sonar_min_range < self.sonar_max_range:
            raise ValueError("sonar_min_range/sonar_max_range: need 0 < min < max")


def noise_rng(seed: int, step: int, sensor: str) -> np.random.Generator:
    """The generator for one sensor's noise at one step."""
    return np.random.Generator(np.random.PCG64([int(seed) & 0xFFFFFFFF, int(step), _STREAMS[sensor]]))


# Per-pixel noise through 256-quantile tables: a uint8 draw and a gather cost ~10x less than
# numpy's normal/Rayleigh samplers on a 96 x 128 x 3 frame, and 256 levels are far finer than the
# noise (2.5 grey levels).
_QUANTILES = (np.arange(256) + 0.5) / 256
STANDARD_NORMAL_TABLE = np.array([NormalDist().inv_cdf(q) for q in _QUANTILES], dtype=np.float32)
UNIT_MEAN_RAYLEIGH_TABLE = (math.sqrt(2 / math.pi) * np.sqrt(-2 * np.log1p(-_QUANTILES))).astype(np.float32)


def table_noise(rng: np.random.Generator, table: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Samples (float32, ``shape``) from the distribution whose 256 quantiles are ``table``."""
    return table[rng.integers(0, 256, size=shape, dtype=np.uint8)]


def gaussian_kernel(size: int = 5, sigma: float = 1.0) -> np.ndarray:
    x = np.arange(size) - (size - 1) / 2
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def blur2d(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Separable same-size blur with edge padding over the last two axes; ``image`` (..., H, W).

    Along W, then along H; each pass sums ``kernel[i] x shifted image`` in kernel order (float64
    for a float64 kernel), accumulated in place."""
    r = len(kernel) // 2
    padded = np.pad(image, [(0, 0)] * (image.ndim - 2) + [(r, r), (r, r)], mode="edge")
    h, w = image.shape[-2:]
    rows = _weighted_shifts(padded, kernel, w, axis=-1)
    return _weighted_shifts(rows, kernel, h, axis=-2)


def _weighted_shifts(array: np.ndarray, kernel: np.ndarray, size: int, axis: int) -> np.ndarray:
    """sum_i kernel[i] * array[i:i + size] along ``axis`` (-1 or -2), summed in the order of i."""
    def shifted(i: int) -> np.ndarray:
        return array[..., i:i + size] if axis == -1 else array[..., i:i + size, :]

    total = kernel[0] * shifted(0)
    term = np.empty_like(total)
    for i in range(1, len(kernel)):
        np.multiply(kernel[i], shifted(i), out=term)
        total += term
    return total


class Camera:
    """RGB camera: a clean MuJoCo render plus per-pixel range, then water image formation.

    ``I_c = J_c e^{-c_c d} (s + (1 - s) e^{-c_c d} / (1 + (d/d0)^2)) + B_c (1 - e^{-c_c d}) + n``
    with c = a + b from the Jerlov coefficient (direct attenuation), s the ambient share of the
    illumination (the lamp share travels d twice and spreads: artificial-light falloff),
    B_c = (b_c / c_c) E the veiling light (backscatter; albedo b/c times the scene illumination E),
    and Gaussian sensor noise n, all times a fixed exposure gain. Range d comes from the same
    render's depth buffer.
    """

    def __init__(self, model: mujoco.MjModel, config: SensorConfig, jerlov: float, lighting) -> None:
        self.config = config
        self.model = model
        self.height, self.width = config.image_height, config.image_width
        self._renderer = gl.OffscreenRenderer(model, self.height, self.width, camera="front", hide_group=1)
        a, b = jerlov_coefficients(jerlov)
        self.attenuation = (a + b).astype(np.float32)  # (3,)
        illumination = lighting.ambient + 0.5 * lighting.sun + 0.4 * lighting.lamp
        self.veiling = (config.backscatter_gain * (b / (a + b)) * illumination).astype(np.float32)
        self.ambient_share = float(lighting.ambient + 0.5 * lighting.sun) / float(
            lighting.ambient + 0.5 * lighting.sun + lighting.lamp)
        fy = (self.height / 2) / math.tan(math.radians(config.camera_fovy) / 2)
        ys, xs = np.mgrid[0:self.height, 0:self.width].astype(np.float32)
        self._ray_factor = np.sqrt(1 + ((xs + 0.5 - self.width / 2) / fy) ** 2
                                   + ((ys + 0.5 - self.height / 2) / fy) ** 2).astype(np.float32)
        self._far = float(model.vis.map.zfar * model.stat.extent)

    def render_clean(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Clean RGB uint8 (H, W, 3) and range along each pixel's ray (H, W) m (inf: no hit)."""
        rgb, depth = self._renderer.render(data)
        distance = depth * self._ray_factor
        distance[depth >= 0.999 * self._far] = np.inf
        return rgb, distance

    def observe(self, data: mujoco.MjData, rng: np.random.Generator) -> np.ndarray:
        """Underwater RGB uint8 (H, W, 3)."""
        rgb, distance = self.render_clean(data)
        return self.form_image(rgb, distance, rng)

    def form_image(self, rgb: np.ndarray, distance: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Apply water image formation to a clean render; see the class docstring."""
        d = np.minimum(distance, 1e3)[..., None]
        transmission = np.exp(-self.attenuation * d)  # (H, W, 3)
        lamp = (1 - self.ambient_share) / (1 + (d * (1 / self.config.light_falloff_distance)) ** 2)
        image = rgb * ((1 / 255) * transmission * (self.ambient_share + lamp * transmission))
        image += self.veiling * (1 - transmission)
        image *= self.config.camera_exposure
        image += table_noise(rng, STANDARD_NORMAL_TABLE, image.shape) * self.config.camera_noise
        return (np.clip(image, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)

    def close(self) -> None:
        self._renderer.close()


class Sonar:
    """Forward-looking imaging sonar from a ray fan (bearing x elevation), Stonefish-style.

    Per ray: intensity = clamp(n . (-ray), 0, 1) x reflectivity. Per beam, returns are binned by
    range: a bin sums the echoes of the rays that land in it weighted by the vertical beam
    pattern (a taper fading the top and bottom 20 % of the fan), over ``sonar_full_bin_rays``;
    then per-beam multiplicative noise N(1, s_mul),
    Rayleigh speckle on the returns, a Gaussian blur (beam interference), gain, additive noise
    N(0, s_add) and a clamp to [0, 1].
    Output: polar image (beams, bins), bearing left to right (port to starboard), range near to
    far. Independent of optical turbidity.
    """

    def __init__(self, model: mujoco.MjModel, config: SensorConfig, reflectivity: np.ndarray,
                 vehicle_body: int, mount: tuple[float, float, float]) -> None:
        self.config = config
        self.model = model
        self.vehicle_body = vehicle_body
        self.mount = np.asarray(mount, dtype=float)
        self.reflectivity = reflectivity  # (ngeom,)
        nb, ne = config.sonar_beams, config.sonar_elevation_rays
        bearing = np.radians(np.linspace(config.sonar_horizontal_fov / 2, -config.sonar_horizontal_fov / 2, nb))
        half_v = config.sonar_vertical_fov / 2
        elevation = np.radians(-config.sonar_tilt + np.linspace(-half_v, half_v, ne))
        b, e = np.meshgrid(bearing, elevation, indexing="ij")  # (nb, ne)
        self._dirs_body = np.stack([np.cos(e) * np.cos(b), np.cos(e) * np.sin(b), np.sin(e)], -1).reshape(-1, 3)
        u = np.abs(np.linspace(-1, 1, ne))
        taper = np.clip((1 - u) / 0.4, 0, 1)  # fades the outer 20 % on each side
        taper = np.where(taper > 0, taper, 0.05)
        self._taper = np.tile(taper, nb)  # vertical beam pattern per ray, 1 at the centre
        self._beam_of_ray = np.repeat(np.arange(nb), ne)
        self._nray = nb * ne
        self._dist = np.zeros(self._nray)
        self._geom = np.zeros(self._nray, dtype=np.int32)
        self._normal = np.zeros(self._nray * 3)
        self._fans: tuple[np.ndarray, ...] | None = None  # echoes_many's ray buffers (N worlds)
        # Stonefish blurs 5x5 (sigma 1) at 512 x 500; at our ~4x coarser grid that is 3x3, sigma 0.6.
        self._kernel = gaussian_kernel(3, 0.6)
        self.bin_width = (config.sonar_max_range - config.sonar_min_range) / config.sonar_bins

    def cast(self, data: mujoco.MjData, out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ray fan from the sonar: distances (nray,), geom ids, world normals (nray, 3), world dirs.

        ``out``: (distances, geom ids, normals (nray * 3,)) arrays to fill instead of this sonar's
        own buffers (which the next call overwrites)."""
        dist, geom, normal = out if out is not None else (self._dist, self._geom, self._normal)
        rot = data.xmat[self.vehicle_body].reshape(3, 3)
        origin = data.xpos[self.vehicle_body] + rot @ self.mount
        dirs = self._dirs_body @ rot.T
        mujoco.mj_multiRay(self.model, data, origin, dirs.reshape(-1), None, 1, self.vehicle_body,
                           geom, dist, normal, self._nray, self.config.sonar_max_range)
        return dist, geom, normal.reshape(-1, 3), dirs

    def observe(self, data: mujoco.MjData, rng: np.random.Generator) -> np.ndarray:
        """Polar intensity image float32 (beams, bins) in [0, 1]."""
        return self.add_noise(self.echoes(data)[None], rng)[0]

    def echoes(self, data: mujoco.MjData) -> np.ndarray:
        """The noise-free echo image float32 (beams, bins) before noise, blur and gain."""
        return self.echoes_many([data])[0]

    def echoes_many(self, datas: list[mujoco.MjData]) -> np.ndarray:
        """Echo images (N, beams, bins) of N worlds of this model (e.g. the oracle's candidate
        worlds): one ray fan per world, then the intensities and range binning of every hit at
        once. Image i is what ``echoes(datas[i])`` would be on its own (elementwise operations,
        each bin summing its rays in the fan's order)."""
        cfg = self.config
        count = len(datas)
        if self._fans is None or len(self._fans[0]) < count:  # ray buffers, kept between calls
            self._fans = (np.zeros((count, self._nray)), np.zeros((count, self._nray), dtype=np.int32),
                          np.zeros((count, self._nray * 3)), np.zeros((count, self._nray, 3)))
        dist, geom, normal, dirs = (buffer[:count] for buffer in self._fans)
        for i, data in enumerate(datas):
            dirs[i] = self.cast(data, (dist[i], geom[i], normal[i]))[3]
        hit = (dist >= cfg.sonar_min_range) & (dist < cfg.sonar_max_range) & (geom >= 0)
        n = normal.reshape(count, -1, 3)
        # Lambert's cosine -n . d, summed x, y, z in that order (as numpy's sum over the last axis).
        cosine = n[..., 0] * dirs[..., 0] + n[..., 1] * dirs[..., 1] + n[..., 2] * dirs[..., 2]
        lambert = np.clip(-cosine, 0.0, 1.0)
        intensity = lambert * self.reflectivity[np.where(geom >= 0, geom, 0)] * self._taper
        bins = ((dist - cfg.sonar_min_range) / self.bin_width).astype(np.int64)
        pixels = cfg.sonar_beams * cfg.sonar_bins
        flat = np.arange(count)[:, None] * pixels + self._beam_of_ray * cfg.sonar_bins + bins
        image = np.bincount(flat[hit], weights=intensity[hit], minlength=count * pixels)
        return image.reshape(count, cfg.sonar_beams, cfg.sonar_bins).astype(np.float32) * (1 / cfg.sonar_full_bin_rays)

    def add_noise(self, echoes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noise, blur, gain and clamp on echo images (N, beams, bins) that share one step's
        noise draw ``rng`` (e.g. the oracle's candidate worlds at t+K: the live sonar of that step
        would draw exactly this noise); each image equals what ``observe`` makes of it. The
        images are processed NOISE_CHUNK at a time (elementwise and per-image work: the same
        numbers, with the float64 temporaries of a chunk in cache)."""
        cfg = self.config
        shape = echoes.shape[1:]
        # The draws in their fixed order: per-beam gain, speckle, additive noise.
        beam_gain = rng.normal(1.0, cfg.sonar_noise_multiplicative, size=(cfg.sonar_beams, 1))
        speckle = (1 - cfg.sonar_speckle) + cfg.sonar_speckle * table_noise(rng, UNIT_MEAN_RAYLEIGH_TABLE, shape)
        additive = (cfg.sonar_gain * cfg.sonar_noise_additive) * table_noise(rng, STANDARD_NORMAL_TABLE, shape)
        out = np.empty(echoes.shape, dtype=np.float32)
        for start in range(0, len(echoes), NOISE_CHUNK):
            image = np.array(echoes[start:start + NOISE_CHUNK], dtype=np.float32)  # float32, scaled in place
            image *= beam_gain
            image *= speckle
            blurred = blur2d(image, self._kernel)
            blurred *= cfg.sonar_gain
            blurred += additive
            np.clip(blurred, 0.0, 1.0, out=blurred)
            out[start:start + NOISE_CHUNK] = blurred
        return out

    def bin_of_range(self, r: float) -> int:
        """Index of the range bin that holds range ``r`` m."""
        return int((r - self.config.sonar_min_range) / self.bin_width)


class Dvl:
    """Doppler velocity log: four beams at azimuth 45 + k 90 degrees, tilted from vertical.

    Velocity over ground in the body frame at the DVL mount, noise std = fraction |v| + floor;
    altitude = shortest beam range x cos(beam angle). Lock is lost (velocity and altitude
    reported as 0, valid = False) when a beam finds no bottom within range or during a
    scheduled loss window.
    """

    def __init__(self, model: mujoco.MjModel, config: SensorConfig, vehicle_body: int,
                 mount: tuple[float, float, float]) -> None:
        self.model, self.config, self.vehicle_body = model, config, vehicle_body
        self.mount = np.asarray(mount, dtype=float)
        tilt = math.radians(config.dvl_beam_angle)
        az = np.radians([45.0, 135.0, 225.0, 315.0])
        self._dirs_body = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az),
                                    -np.cos(tilt) * np.ones(4)], -1)
        self._cos_tilt = math.cos(tilt)
        self._dist = np.zeros(4)
        self._geom = np.zeros(4, dtype=np.int32)

    def measure(self, data: mujoco.MjData, velocity_world: np.ndarray, angular_body: np.ndarray,
                scheduled_loss: bool, rng: np.random.Generator) -> tuple[np.ndarray, float, bool]:
        """(velocity (3,) body m/s, altitude m, valid)."""
        noise = rng.normal(0.0, 1.0, size=4)
        rot = data.xmat[self.vehicle_body].reshape(3, 3)
        origin = data.xpos[self.vehicle_body] + rot @ self.mount
        mujoco.mj_multiRay(self.model, data, origin, (self._dirs_body @ rot.T).reshape(-1), None, 1,
                           self.vehicle_body, self._geom, self._dist, None, 4, self.config.dvl_max_range)
        locked = bool(np.all(self._dist > 0.05)) and not scheduled_loss
        if not locked:
            return np.zeros(3), 0.0, False
        v_body = rot.T @ velocity_world + np.cross(angular_body, self.mount)
        sigma = self.config.dvl_noise_fraction * np.linalg.norm(v_body) + self.config.dvl_noise_floor
        altitude = float(self._dist.min() * self._cos_tilt)
        return v_body + sigma * noise[:3], altitude + 0.01 * noise[3], True


def imu_measure(rot: np.ndarray, quat_wxyz: np.ndarray, angular_body: np.ndarray,
                accel_world: np.ndarray, config: SensorConfig, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IMU: gyro (3,) rad/s body, specific force (3,) m/s^2 body (includes gravity: +9.81 z at
    rest), orientation quaternion (4,) wxyz with small-angle noise."""
    noise = rng.normal(0.0, 1.0, size=9)
    gyro = angular_body + config.gyro_noise * noise[:3]
    specific_force = rot.T @ (accel_world - np.array([0.0, 0.0, -9.81])) + config.accel_noise * noise[3:6]
    dq = np.empty(4)
    mujoco.mju_axisAngle2Quat(dq, noise[6:9] / max(np.linalg.norm(noise[6:9]), 1e-12),
                              config.orientation_noise * float(np.linalg.norm(noise[6:9])))
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, quat_wxyz, dq)
    return gyro, specific_force, quat


def pressure_measure(depth: float, density: float, config: SensorConfig, rng: np.random.Generator) -> float:
    """Gauge pressure in Pa for ``depth`` m below the surface (0 above it)."""
    return max(depth, 0.0) * density * 9.81 + config.pressure_noise * float(rng.normal())
