"""Procedural driving scenes: *what* is where and how it moves (no rendering here).

A scene is a `SceneSpec` of small numpy arrays (picklable, so DataLoader workers can render
it). Frames: world = camera frame of frame 0 (OpenCV: x right, y down, z forward); the ground
is the plane y = CAM_HEIGHT. Every object is a union of boxes in its local frame (origin on the
ground at its footprint centre, local y down, local z = its length) that *translates* with a
constant velocity in metres per frame (no rotation, so normals and Lambertian shading are
constant and brightness constancy holds). Velocity 0 = static.

Traffic that matters for DS-Depth: parked cars (static), oncoming cars, crossing pedestrians
and cars, walkers on the pavement, and (with prob. 0.85) a car ahead in the camera's lane
moving *with* the camera at exactly its forward speed - a static cost volume puts it at infinity.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

CAM_HEIGHT = 1.65  # metres, KITTI's camera height
# texture kinds (index into the shader table of synthetic_render.py)
ROAD, GROUND, PAVEMENT, FACADE, POLE, CAR, PED = range(7)
MOVER_KINDS = ("lead car", "oncoming car", "crossing car", "crossing pedestrian", "walker")
KIND_NAMES = ("road", "ground", "pavement", "facade", "pole", "car", "pedestrian")
CROSSING_CAR_PROB = 0.4  # chance of a crossing car per scene (`make_scene`)


def default_intrinsics(width: int, height: int) -> np.ndarray:
    """3x3 K: KITTI's horizontal field of view (fx = 0.58 W, as Monodepth2), square pixels,
    principal point (W/2, H/2) in this project's pixel convention (pixel centres at integers)."""
    f = 0.58 * width
    return np.array([[f, 0, 0.5 * width], [0, f, 0.5 * height], [0, 0, 1]], dtype=np.float64)


# A window keeps the sensor's principal point at least this share of its width/height from its edges.
# Under forward motion a pixel's depth hypotheses slide toward the focus of expansion (the principal
# point): with it outside the window the near bins leave the source frame and the volume is masked.
# Measured with benchmarks/window_camera.py (tiny bins, 64x24 grid, oracle RGB volume): see the tiny preset.
WINDOW_MARGIN = 0.25


def window_intrinsics(seed: int, width: int, height: int, sensor, margin=WINDOW_MARGIN) -> np.ndarray:
    """K of a width x height window of a larger sensor (W_s, H_s) camera (`default_intrinsics` of the
    sensor): the focal length in pixels is the sensor's, the principal point moves with the window.
    The window's top-left corner is drawn uniformly (multiples of 8 px) from its own stream of `seed`,
    so the scene itself does not depend on it. margin (0..0.5): the principal point stays inside the
    window, at least margin * width (height) from its edges (0.5: centred); None: anywhere across, at
    a height that keeps the horizon (the sensor's middle row) in view. A wide sensor seen through small
    windows keeps a long focal length in pixels, i.e. the parallax a cost volume needs, at the pixel
    cost of the window."""
    sw, sh = (int(v) for v in sensor)
    if sw < width or sh < height:
        raise ValueError(f"sensor {sw}x{sh} must be at least the window size {width}x{height}")
    K = default_intrinsics(sw, sh)
    rng = np.random.default_rng([int(seed), 7])
    if margin is None:
        xlo, xhi = 0, sw - width
        ylo, yhi = max(0, sh // 2 - height), min(sh - height, sh // 2)  # rows y0 .. y0 + height hold sh / 2
    else:
        if not 0 <= margin <= 0.5:
            raise ValueError(f"window margin must be in 0..0.5, got {margin}")
        # x0 in [cx - (1 - m) W, cx - m W] (and inside the sensor), rounded inwards to multiples of 8
        span = lambda c, n, s: (max(0, int(np.ceil((c - (1 - margin) * n) / 8)) * 8),
                                min(s - n, int(np.floor((c - margin * n) / 8)) * 8))
        (xlo, xhi), (ylo, yhi) = span(K[0, 2], width, sw), span(K[1, 2], height, sh)
        if xhi < xlo or yhi < ylo:  # no multiple of 8 fits: the exactly centred window
            xlo = xhi = int(round(K[0, 2] - width / 2))
            ylo = yhi = int(round(K[1, 2] - height / 2))
    x0 = xlo + 8 * int(rng.integers(0, (xhi - xlo) // 8 + 1))
    y0 = ylo + 8 * int(rng.integers(0, (yhi - ylo) // 8 + 1))
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def rot_y(a: float) -> np.ndarray:
    """Rotation about the (down-pointing) y axis; positive a turns z (forward) towards +x (right)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@dataclass
class SceneSpec:
    width: int
    height: int
    num_frames: int
    K: np.ndarray                     # 3x3 float64
    cam: np.ndarray                   # (speed, lat_amp, lat_period, lat_phase, yaw_amp, yaw_period, yaw_phase)
    kind: np.ndarray                  # (n,) int   texture kind per object
    color: np.ndarray                 # (n, 3)     main albedo
    color2: np.ndarray                # (n, 3)     secondary albedo
    params: np.ndarray                # (n, 4)     per-kind texture parameters
    tex_seed: np.ndarray              # (n,) int   noise seed
    p0: np.ndarray                    # (n, 3)     local origin in world at frame 0
    vel: np.ndarray                   # (n, 3)     metres per frame, world
    yaw: np.ndarray                   # (n,)       constant orientation
    box_obj: np.ndarray               # (m,) int   owning object of each box
    box_center: np.ndarray            # (m, 3)     local
    box_half: np.ndarray              # (m, 3)     local half extents

    @property
    def num_objects(self) -> int:
        return len(self.kind)

    def cam_to_world(self, t: float) -> np.ndarray:
        """4x4 float64 camera-to-world pose of frame t (any real t, also t < 0)."""
        speed, la, lp, lph, ya, yp, yph = self.cam
        T = np.eye(4)
        T[:3, :3] = rot_y(ya * np.sin(2 * np.pi * t / yp + yph))
        T[:3, 3] = (la * np.sin(2 * np.pi * t / lp + lph), 0.0, speed * t)
        return T

    def object_positions(self, t: float) -> np.ndarray:
        """(n, 3) world position of every object's local origin at frame t."""
        return self.p0 + self.vel * t

    def object_rotations(self) -> np.ndarray:
        """(n, 3, 3) local-to-world rotations (constant over time)."""
        return np.stack([rot_y(a) for a in self.yaw]) if len(self.yaw) else np.zeros((0, 3, 3))

    @property
    def moving(self) -> np.ndarray:
        """(n,) bool: objects with a non-zero velocity (the dynamic mask)."""
        return np.abs(self.vel).sum(1) > 0

    def mover_kinds(self) -> np.ndarray:
        """(n,) str: each object's part in the street, "" for a static one, else one of MOVER_KINDS, read from its
        kind and velocity: "lead car" (ahead in the camera's lane at its speed, `_lead_car`), "oncoming car"
        (`_oncoming_cars`), "crossing car" / "crossing pedestrian" (sideways, `_crossers`), "walker" (along a
        pavement, `_walkers`)."""
        out = np.full(self.num_objects, "", dtype=object)
        for i, (k, v) in enumerate(zip(self.kind, self.vel)):
            if not np.abs(v).sum() > 0:
                continue
            if v[0] != 0:
                out[i] = "crossing car" if k == CAR else "crossing pedestrian"
            elif k == CAR:
                out[i] = "lead car" if v[2] > 0 else "oncoming car"
            else:
                out[i] = "walker"
        return out


@dataclass
class _Builder:
    rng: np.random.Generator
    objs: List[dict] = field(default_factory=list)
    boxes: List[tuple] = field(default_factory=list)

    def add(self, kind, pos, boxes, color, color2=(0, 0, 0), params=(0, 0, 0, 0), vel=(0, 0, 0), yaw=0.0):
        """boxes: [(center_local, half_local)], local y down (a box standing on the ground has
        center y = -half_y)."""
        i = len(self.objs)
        self.objs.append(dict(kind=kind, pos=pos, color=color, color2=color2, params=params,
                              vel=vel, yaw=yaw, seed=int(self.rng.integers(1 << 30))))
        for c, h in boxes:
            self.boxes.append((i, c, h))
        return i

    def spec(self, width, height, num_frames, K, cam) -> SceneSpec:
        o = self.objs
        arr = lambda k, dt=np.float64: np.array([d[k] for d in o], dtype=dt)
        return SceneSpec(
            width=width, height=height, num_frames=num_frames, K=K, cam=np.asarray(cam, np.float64),
            kind=arr("kind", np.int64), color=arr("color"), color2=arr("color2"), params=arr("params"),
            tex_seed=arr("seed", np.int64), p0=arr("pos"), vel=arr("vel"), yaw=arr("yaw"),
            box_obj=np.array([b[0] for b in self.boxes], np.int64),
            box_center=np.array([b[1] for b in self.boxes], np.float64),
            box_half=np.array([b[2] for b in self.boxes], np.float64))


def _stand(w, h, l, y0=0.0):
    """One box of width w (x), height h (y, upwards), length l (z) standing at height y0."""
    return ((0.0, -(y0 + h / 2), 0.0), (w / 2, h / 2, l / 2))


def _car_boxes(rng):
    L, Wd = rng.uniform(3.8, 4.8), rng.uniform(1.65, 1.9)
    hb, hc = rng.uniform(0.85, 1.05), rng.uniform(0.45, 0.6)
    lc = L * rng.uniform(0.45, 0.6)
    cab = ((0.0, -(hb + hc / 2), rng.uniform(-0.1, 0.2) * L), (Wd * 0.43, hc / 2, lc / 2))
    return [_stand(Wd, hb, L), cab], (L, Wd, hb, hc)


def _car_colors(rng):
    palette = np.array([[0.75, 0.1, 0.1], [0.1, 0.2, 0.6], [0.85, 0.85, 0.85], [0.15, 0.15, 0.15],
                        [0.6, 0.6, 0.62], [0.1, 0.45, 0.2], [0.9, 0.7, 0.1], [0.4, 0.25, 0.15]])
    c = palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.1) + rng.uniform(-0.05, 0.05, 3)
    return np.clip(c, 0.03, 0.97), np.clip(rng.uniform(0.05, 0.2, 3), 0, 1)


@dataclass
class _Street:
    """The stretch of street a sequence drives along: z from z_lo to z_hi (world metres; centre zc,
    half length zl), the camera's forward speed (metres per frame), the lane width, the parking strips'
    widths (0 = none) and the road's edges x_r (right) and x_l (left)."""
    speed: float
    z_lo: float
    z_hi: float
    lane: float = 0.0
    park_r: float = 0.0
    park_l: float = 0.0

    @property
    def zc(self) -> float:
        return (self.z_lo + self.z_hi) / 2

    @property
    def zl(self) -> float:
        return (self.z_hi - self.z_lo) / 2

    @property
    def x_r(self) -> float:
        return self.lane / 2 + self.park_r

    @property
    def x_l(self) -> float:
        return -1.5 * self.lane - self.park_l

    def z_cam(self, t: float) -> float:
        """The camera's z at frame t."""
        return self.speed * t


def _camera_path(rng: np.random.Generator):
    """(speed, lat_amp, lat_period, lat_phase, yaw_amp, yaw_period, yaw_phase): `SceneSpec.cam`."""
    speed = rng.uniform(0.5, 1.5)
    return (speed, rng.uniform(0.0, 0.3), rng.uniform(25, 60), rng.uniform(0, 2 * np.pi),
            np.deg2rad(rng.uniform(0.0, 1.5)), rng.uniform(15, 40), rng.uniform(0, 2 * np.pi))


def _road(b: _Builder, rng: np.random.Generator, street: _Street) -> None:
    """Draws the lane width and parking strips into `street` and adds the road: a thin slab whose top
    face is the ground plane; params = lane geometry for the markings."""
    street.lane = rng.uniform(3.2, 3.8)
    street.park_r, street.park_l = (rng.uniform(2.0, 2.4) if rng.random() < 0.7 else 0.0 for _ in range(2))
    x_l, x_r, lane = street.x_l, street.x_r, street.lane
    grey = rng.uniform(0.22, 0.34)
    b.add(ROAD, (0, CAM_HEIGHT, street.zc), [((0.5 * (x_l + x_r), 0.05, 0.0), (0.5 * (x_r - x_l), 0.05, street.zl))],
          color=(grey, grey, grey * 1.04), params=(lane / 2, -lane / 2, -1.5 * lane, rng.uniform(4, 8)))


def _facades(b: _Builder, rng: np.random.Generator, street: _Street, side: int, xout: float) -> None:
    """Consecutive buildings at varied set-backs behind the pavement's outer edge xout, with gaps."""
    z = street.z_lo
    while z < street.z_hi:
        length = rng.uniform(6, 28)
        if rng.random() < 0.15:
            z += rng.uniform(3, 12)
            continue
        setback, depth, h = rng.uniform(0, 6), rng.uniform(8, 14), rng.uniform(5, 24)
        xf = xout + side * (setback + depth / 2)
        wall = np.clip(rng.uniform(0.25, 0.85, 3) * rng.uniform(0.7, 1.0), 0.05, 0.95)
        params = (rng.uniform(0.2, 0.3), rng.uniform(0.06, 0.09), rng.uniform(2.5, 4.5), rng.uniform(2.8, 3.4))
        b.add(FACADE, (xf, CAM_HEIGHT, z + length / 2), [_stand(depth, h, length)], color=wall,
              color2=rng.uniform(0.08, 0.3, 3), params=params)
        z += length


def _poles(b: _Builder, rng: np.random.Generator, street: _Street, side: int, x_edge: float, kerb: float) -> None:
    """Poles at the kerb (on the pavement of height `kerb`), 12 - 30 m apart."""
    z = street.z_lo + rng.uniform(0, 20)
    while z < street.z_hi:
        height = rng.uniform(4, 7)
        c = rng.uniform(0.3, 0.6)
        b.add(POLE, (x_edge + side * 0.4, CAM_HEIGHT - kerb, z), [_stand(0.16, height, 0.16)], color=(c, c, c * 1.05))
        z += rng.uniform(12, 30)


def _parked_cars(b: _Builder, rng: np.random.Generator, street: _Street, side: int, x_edge: float,
                 park: float) -> None:
    """Parked cars on a parking strip of width `park` (none when 0); 30 % of the slots stay empty."""
    if park <= 0:
        return
    z = street.z_lo + rng.uniform(0, 8)
    while z < street.z_hi:
        boxes, (length, *dims) = _car_boxes(rng)
        if rng.random() < 0.7:
            c1, c2 = _car_colors(rng)
            b.add(CAR, (x_edge - side * park / 2, CAM_HEIGHT, z + length / 2), boxes, c1, c2, params=(*dims, length))
        z += length + rng.uniform(1.0, 8.0)


def _roadside(b: _Builder, rng: np.random.Generator, street: _Street, side: int, x_edge: float) -> tuple:
    """One side of the street (side 1 right, -1 left, from the road edge x_edge outwards): pavement,
    ground, façades, poles, parked cars. Returns (side, x_edge, xout, kerb height) for the walkers."""
    pw, kerb = rng.uniform(1.8, 4.0), rng.uniform(0.12, 0.18)
    xin, xout = x_edge, x_edge + side * pw
    c = rng.uniform(0.5, 0.68)
    b.add(PAVEMENT, (0.5 * (xin + xout), CAM_HEIGHT, street.zc), [_stand(pw, kerb, 2 * street.zl)],
          color=(c, c * 0.98, c * 0.95), params=(rng.uniform(0.4, 0.8), kerb, 0, 0))
    gx0, gx1 = xout, xout + side * 120.0
    gc = rng.uniform(0.25, 0.4)
    b.add(GROUND, (0.5 * (gx0 + gx1), CAM_HEIGHT, street.zc), [((0, 0.05, 0), (60.0, 0.05, street.zl))],
          color=(gc * 0.8, gc, gc * 0.6), color2=(gc, gc * 0.9, gc * 0.7))
    _facades(b, rng, street, side, xout)
    _poles(b, rng, street, side, x_edge, kerb)
    _parked_cars(b, rng, street, side, x_edge, street.park_r if side == 1 else street.park_l)
    return side, x_edge, xout, kerb


def _mover(b: _Builder, rng: np.random.Generator, kind: int, pos, boxes, vel, yaw: float = 0.0,
           dims=(0, 0, 0, 0)) -> None:
    """A moving object with its own colours (a car's from the car palette)."""
    if kind == CAR:
        c1, c2 = _car_colors(rng)
    else:
        c1, c2 = rng.uniform(0.15, 0.9, 3), rng.uniform(0.05, 0.6, 3)
    b.add(kind, pos, boxes, c1, c2, params=dims, vel=vel, yaw=yaw)


def _ped_boxes(rng: np.random.Generator):
    h = rng.uniform(1.5, 1.9)
    return [_stand(rng.uniform(0.45, 0.6), h, rng.uniform(0.3, 0.4))], (h, rng.uniform(), 0, 0)


def _car_mover_dims(dims) -> tuple:
    """`_car_boxes`' (length, width, body height, cabin height) -> the texture params (width, body, cabin, length)."""
    return (*dims[1:], dims[0])


def _lead_car(b: _Builder, rng: np.random.Generator, street: _Street) -> Optional[float]:
    """With prob. 0.85 a car ahead in the camera lane at exactly the camera's forward speed (a static
    cost volume puts it at infinity). Returns its distance ahead, None without one."""
    if rng.random() >= 0.85:
        return None
    d_lead = rng.uniform(9, 25)
    boxes, dims = _car_boxes(rng)
    _mover(b, rng, CAR, (rng.uniform(-0.2, 0.2), CAM_HEIGHT, d_lead + dims[0] / 2), boxes, (0, 0, street.speed),
           dims=_car_mover_dims(dims))
    return d_lead


def _oncoming_cars(b: _Builder, rng: np.random.Generator, street: _Street, num_frames: int) -> None:
    """1 - 3 oncoming cars in the left lane, passing the camera at a random time."""
    for _ in range(rng.integers(1, 4)):
        v, tp = rng.uniform(0.4, 1.3), rng.uniform(0, num_frames + 15)
        boxes, dims = _car_boxes(rng)
        _mover(b, rng, CAR, (-street.lane + rng.uniform(-0.2, 0.2), CAM_HEIGHT, street.z_cam(tp) + v * tp), boxes,
               (0, 0, -v), dims=_car_mover_dims(dims))


def _crossers(b: _Builder, rng: np.random.Generator, street: _Street, num_frames: int,
              d_lead: Optional[float], car_prob: float = CROSSING_CAR_PROB) -> None:
    """Pedestrians (1 - 3) and, with prob. `car_prob`, a car crossing: at time tc at x = 0, distance d ahead;
    far enough ahead that they have left the camera's path (|x| > 3 m) before the camera gets there (no
    camera inside a box), and 7 m or more from the lead car."""
    n_ped = rng.integers(1, 4)
    for k in range(n_ped + (rng.random() < car_prob)):
        is_car = k >= n_ped
        vx = rng.uniform(0.4, 1.0) if is_car else rng.uniform(0.08, 0.2)
        vx *= rng.choice([-1, 1])
        d = max(8.0, 3.5 * street.speed / abs(vx)) + rng.uniform(0, 15)
        if d_lead is not None and abs(d - d_lead) < 7:
            d = d_lead + 7 + rng.uniform(0, 8)
        tc = rng.uniform(-3, num_frames * 0.8)
        pos = (-vx * tc, CAM_HEIGHT, street.z_cam(tc) + d)
        if is_car:
            boxes, dims = _car_boxes(rng)
            _mover(b, rng, CAR, pos, boxes, (vx, 0, 0), yaw=np.pi / 2, dims=_car_mover_dims(dims))
        else:
            boxes, dims = _ped_boxes(rng)
            _mover(b, rng, PED, pos, boxes, (vx, 0, 0), dims=dims)


def _walkers(b: _Builder, rng: np.random.Generator, street: _Street, num_frames: int, sides: List[tuple]) -> None:
    """0 - 4 walkers along the pavements (`sides`: `_roadside`'s returns)."""
    for _ in range(rng.integers(0, 5)):
        side, x_edge, xout, kerb = sides[rng.integers(2)]
        vz = rng.uniform(0.08, 0.16) * rng.choice([-1, 1])
        boxes, dims = _ped_boxes(rng)
        _mover(b, rng, PED, (0.5 * (x_edge + xout), CAM_HEIGHT - kerb,
                             street.z_cam(rng.uniform(0, num_frames)) + rng.uniform(5, 40)),
               boxes, (0, 0, vz), dims=dims)


def make_scene(seed: int, width: int = 256, height: int = 96, num_frames: int = 20, sensor=None,
               window_margin=WINDOW_MARGIN, crossing_car_prob: float = CROSSING_CAR_PROB) -> SceneSpec:
    """A deterministic scene for a sequence of `num_frames` frames (frame ids 0..num_frames-1).
    sensor: None renders the whole field of view at width x height; (W_s, H_s) renders a width x height
    window of a W_s x H_s camera (`window_intrinsics`, `window_margin`). The parts are drawn from one generator in a
    fixed order (camera path, road, right side, left side, lead car, oncoming cars, crossers, walkers):
    the order is part of what a seed means. crossing_car_prob: the chance of a crossing car. It moves that coin's
    threshold, not the draw, so the default gives the scenes of before the knob; where another value flips the
    coin, the draws after it (the car's own, the walkers') shift. The flow net meets few crossing cars otherwise
    (docs/FIDELITY.md)."""
    if not 0.0 <= crossing_car_prob <= 1.0:
        raise ValueError(f"crossing_car_prob must be in [0, 1], got {crossing_car_prob}")
    if width < 8 or height < 8:
        raise ValueError(f"image size must be at least 8x8, got {width}x{height}")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    rng = np.random.default_rng(seed)
    cam = _camera_path(rng)
    speed = cam[0]
    street = _Street(speed, -40.0, speed * num_frames + 160.0)
    b = _Builder(rng)
    _road(b, rng, street)
    sides = [_roadside(b, rng, street, side, x_edge) for side, x_edge in ((1, street.x_r), (-1, street.x_l))]
    d_lead = _lead_car(b, rng, street)
    _oncoming_cars(b, rng, street, num_frames)
    _crossers(b, rng, street, num_frames, d_lead, crossing_car_prob)
    _walkers(b, rng, street, num_frames, sides)
    K = (default_intrinsics(width, height) if sensor is None
         else window_intrinsics(seed, width, height, sensor, window_margin))
    return b.spec(width, height, num_frames, K, cam)
