"""Renders a `SceneSpec` frame with open3d's CPU ray casting, and its ground truth.

Conventions (docs/DESIGN.md): pixel (x, y) centre = intrinsic coords (x, y); the ray of pixel u is
R_wc K^-1 [x, y, 1] (built here, not by `create_rays_pinhole`, which would add 0.5). Its
direction has camera-z 1, so open3d's `t_hit` (in multiples of the direction) *is* the z-depth.
Sky (rays that hit nothing): depth 0 = invalid, object id 0, colour from the ray direction only
(so it is consistent with a point at infinity).

Textures are functions of the hit point in the object's local frame (they move with it, and only
their filtering follows the pixel footprint, as a camera's integration does, so GT depth, flow and
occlusion describe the image motion), box filtered analytically over the pixel footprint (lines,
bricks, windows) or faded per octave (noise), so one ray per pixel barely aliases and bilinear
warping stays close to brightness constancy. Every surface carries strong broadband texture (a
shared grain plus its material: weathered brick or plaster, asphalt with patches and cracks, slabs,
foliage), because the cost volume can only match what is textured at its own grid
(benchmarks/oracle_volume.py).
Shading: fixed Lambertian sun + ambient, no view-dependent term.
"""
from __future__ import annotations

from typing import Dict

import numpy as np

from dsdepth.data import synthetic_scene

SUN = np.array([0.45, -1.0, 0.3]) / np.linalg.norm([0.45, -1.0, 0.3])  # towards the sun (y down)
AMBIENT, DIFFUSE = 0.5, 0.5
_CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
# 12 triangles of the cube above, counter-clockwise seen from outside
_CUBE_T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int64)


# ---------------------------------------------------------------- procedural texture helpers
_U = np.uint32
_PX, _PY, _PZ, _PS = _U(0x8DA6B343), _U(0xD8163841), _U(0xCB1AB31F), _U(0x165667B1)


def _mix32(h):
    """Avalanche of uint32 hashes (in place) -> floats in [0, 1)."""
    h ^= h >> _U(16)
    h *= _U(0x7FEB352D)
    h ^= h >> _U(15)
    h *= _U(0x846CA68B)
    h ^= h >> _U(16)
    return (h >> _U(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def _lattice(i):
    """int64 lattice coordinates -> uint32 (wrapping, deterministic)."""
    return (i.astype(np.int64) & 0xFFFFFFFF).astype(_U)


def _hash01(ix, iy, iz, seed):
    """Integer lattice coords (int arrays) -> pseudo-random floats in [0, 1)."""
    return _mix32((_lattice(ix) * _PX) ^ (_lattice(iy) * _PY) ^ (_lattice(iz) * _PZ)
                  ^ (_lattice(np.atleast_1d(seed)) * _PS))


def value_noise(p, seed):
    """Smooth 3-D value noise; p (N, 3) lattice units, seed (N,) or int -> (N,) float32 in [0, 1].
    uint32 hashing of the 8 lattice corners (corner offsets added to the pre-multiplied
    coordinates, so each corner costs one xor chain), trilinear with smoothstep weights."""
    hs = _lattice(np.atleast_1d(seed)) * _PS
    h, s = [], []
    for k, P in enumerate((_PX, _PY, _PZ)):
        i = np.floor(p[:, k])
        f = (p[:, k] - i).astype(np.float32)
        s.append(f * f * (np.float32(3) - np.float32(2) * f))
        h.append(_lattice(i) * P)
    hx, hy, hz = h
    hz1 = hz + _PZ
    c = {}
    for dx in (0, 1):
        ax = (hx + _PX if dx else hx) ^ hs
        for dy in (0, 1):
            axy = ax ^ (hy + _PY if dy else hy)
            c0, c1 = _mix32(axy ^ hz), _mix32(axy ^ hz1)
            c[dx, dy] = c0 + s[2] * (c1 - c0)
    y0 = c[0, 0] + s[1] * (c[0, 1] - c[0, 0])
    y1 = c[1, 0] + s[1] * (c[1, 1] - c[1, 0])
    return y0 + s[0] * (y1 - y0)


def fbm(p, seed, freq, octaves, fp, gain=0.5):
    """Zero-mean fractal noise (std ~0.18, about [-0.5, 0.5]), (N,) float32; octave k has frequency
    freq * 2^k cycles per unit of p and amplitude gain^k; octaves whose wavelength approaches the
    pixel footprint fp (N,) fade to their mean instead of aliasing (and are only evaluated where
    they have not faded out: most far pixels skip the fine octaves)."""
    tot = np.zeros(len(p), np.float32)
    seed = np.broadcast_to(np.asarray(seed, np.int64), (len(p),))
    amp = 1.0
    for k in range(octaves):
        f = freq * 2.0 ** k
        w = np.clip(2.0 - 4.0 * fp * f, 0.0, 1.0).astype(np.float32)
        on = np.flatnonzero(w)
        if len(on) == len(p):
            tot += np.float32(amp) * w * (value_noise(p * f, seed + 101 * k) - np.float32(0.5))
        elif len(on):
            tot[on] += np.float32(amp) * w[on] * (value_noise(p[on] * f, seed[on] + 101 * k) - np.float32(0.5))
        else:
            break  # finer octaves fade out wherever this one does
        amp *= gain
    return tot * np.float32(1.6 / sum(gain ** k for k in range(octaves)))


def band(x, a, b, fp):
    """Box-filtered indicator of a <= x < b over a footprint fp: coverage in [0, 1]."""
    fp = np.maximum(fp, 1e-6)
    return np.clip((np.minimum(x + fp / 2, b) - np.maximum(x - fp / 2, a)) / fp, 0.0, 1.0)


def pulse(x, period, width, fp):
    """Box-filtered periodic pulse train: 1 on [k*period, k*period + width), else 0."""
    w = width / period
    fpn = np.maximum(fp / period, 1e-6)
    F = lambda t: np.floor(t) * w + np.minimum(t - np.floor(t), w)
    return np.clip((F(x / period + fpn / 2) - F(x / period - fpn / 2)) / fpn, 0.0, 1.0)


def _mix(a, b, t):
    return a + (b - a) * t[:, None]


# ---------------------------------------------------------------- one shader per object kind
# Every shader gets `g`, the object's broadband grain (`fbm` from 1 to 16 cycles/m, flatter than 1/f
# so that each volume grid, 1/1 to 1/10 of the frame, sees texture at its own scale), and builds its
# material on it: a street's surfaces are rarely flat colour, and matching needs that texture.
# Contrast is multiplicative (`_tone`: albedo * 2^n) so it never goes negative and dark paint keeps it.
def _face_uv(pl, nl):
    """Face coordinates (metres): u along the face, v up the face (height for side faces)."""
    ax = np.argmax(np.abs(nl), 1)
    u = np.where(ax == 0, pl[:, 2], pl[:, 0])
    v = np.where(ax == 1, pl[:, 2], -pl[:, 1])
    return u, v, ax


def _tone(c, n):
    """Albedo c (N, 3) or (3,) brightened / darkened by n (N,) stops."""
    return c * np.exp2(n)[:, None]


def _fade(fp, size):
    """Weight of a feature of `size` metres seen with footprint fp: 1 when resolved, 0 below ~2 px."""
    return np.clip(2.0 - 4.0 * fp / size, 0.0, 1.0)


def _cell(i, j, seed, k=0):
    """Per-cell random numbers in [0, 1) for integer cell coordinates (bricks, tiles, windows)."""
    return _hash01(i.astype(np.int64), j.astype(np.int64), np.full(len(i), k, np.int64), seed)


def _road(pl, nl, fp, o, sp, g):
    """Asphalt: grain, darker repair patches, wheel tracks, cracks, worn markings."""
    c, seed, prm = sp.color[o], sp.tex_seed[o], sp.params[o]
    x, z = pl[:, 0], pl[:, 2]
    er, ctr, el, dash = prm[:, 0], prm[:, 1], prm[:, 2], prm[:, 3]
    wear = fbm(pl * [1.0, 1.0, 0.4], seed + 7, 0.25, 2, fp)  # worn patches, long along the road
    patch = np.clip((wear - 0.06) / 0.04, 0, 1)
    track = sum(band(np.abs(x - xc), 0.55, 1.05, fp) for xc in (0.5 * (er + ctr), 0.5 * (ctr + el)))
    # cracks: a thin level set of a noise (its footprint in noise units ~ its slope, ~0.6 / m, times fp)
    crack = band(fbm(pl, seed + 13, 0.6, 2, fp), -0.012, 0.012, fp * 0.6) * _fade(fp, 0.03)
    a = _tone(c, 3.0 * g + 0.9 * wear - 0.5 * patch - 0.25 * track - 0.9 * crack)
    lw = 0.15
    m = band(x, er - 0.1 - lw, er - 0.1, fp) + band(x, el + 0.1, el + 0.1 + lw, fp)
    m = m + band(x, ctr - lw / 2, ctr + lw / 2, fp) * pulse(z, 2 * dash, dash, fp)
    paint = _tone(np.array([0.8, 0.8, 0.78]), 1.2 * g - 0.6 * np.clip(wear + 0.1, 0, 1))
    return _mix(a, paint, np.clip(m, 0, 1))


def _ground(pl, nl, fp, o, sp, g):
    """Verge: grass and low foliage, patches of dry grass and soil."""
    seed = sp.tex_seed[o]
    t = np.clip(0.5 + 2.5 * fbm(pl, seed, 0.3, 3, fp), 0, 1)
    a = _mix(sp.color[o], sp.color2[o], t)
    soil = np.clip((fbm(pl, seed + 5, 0.5, 2, fp) - 0.12) / 0.06, 0, 1)
    a = _mix(a, np.array([[0.36, 0.28, 0.2]]) * np.ones_like(a), 0.7 * soil)
    return _tone(a, 3.0 * g)  # foliage: dark gaps between bright blades and leaves


def _pavement(pl, nl, fp, o, sp, g):
    """Paving slabs with joints, per-slab shade, stains; darker kerb faces."""
    u, v, ax = _face_uv(pl, nl)
    tile, seed = sp.params[o, 0], sp.tex_seed[o]
    joint = 1 - (1 - pulse(u, tile, 0.03, fp)) * (1 - pulse(v, tile, 0.03, fp))
    iu, iv = np.floor(u / tile), np.floor(v / tile)
    var = (_cell(iu, iv, seed) - 0.5) * 1.0 * _fade(fp, tile)
    stain = fbm(pl, seed + 3, 0.4, 2, fp)
    a = _tone(sp.color[o], var + 2.5 * g + 1.0 * stain - 0.8 * joint)
    return np.where((ax == 1)[:, None], a, a * 0.75)


def _facade(pl, nl, fp, o, sp, g):
    """A building: brick or plaster (by its seed) with streaks and stains, a plinth, a shop band, and
    windows whose glass (reflections, curtains) differs from window to window."""
    u, v, ax = _face_uv(pl, nl)
    c, c2, seed = sp.color[o], sp.color2[o], sp.tex_seed[o]
    bl, bh, wp, fh = (sp.params[o, k] for k in range(4))
    front = (ax != 1).astype(np.float64)
    stain = fbm(pl * [1.0, 0.3, 1.0], seed + 3, 0.3, 2, fp)  # streaks run down the wall
    brick = (seed % 3) != 0
    row = np.floor(v / bh)
    uo = u + 0.5 * bl * (row % 2)
    mortar = (1 - (1 - pulse(v, bh, 0.012, fp)) * (1 - pulse(uo, bl, 0.012, fp))) * brick
    var = (_cell(row, np.floor(uo / bl), seed, 1) - 0.5) * 0.9 * _fade(fp, bh) * brick
    a = _tone(c, var + np.where(brick, 2.4, 3.0) * g + 1.1 * stain)
    a = _mix(a, _tone(np.full(3, 0.7), 1.0 * g), mortar)
    # windows on the upper floors: frame + glass; each window its own glass brightness and tint
    ww, wh = 0.45 * wp, 0.5 * fh
    upper = (v > fh) * front
    fu = pulse(u + 0.5 * (ww + 0.2), wp, ww + 0.2, fp) * pulse(v - 0.3 * fh + 0.1, fh, wh + 0.2, fp)
    gu = pulse(u + 0.5 * ww, wp, ww, fp) * pulse(v - 0.3 * fh, fh, wh, fp)
    shop = band(v, 0.6, 0.75 * fh, fp) * pulse(u, 2 * wp, 1.4 * wp, fp) * front
    frame = np.where((seed % 2 == 0)[:, None], 0.85, 0.2) * np.ones_like(a)
    a = _mix(a, _tone(frame, 1.0 * g), fu * upper)
    gw = np.flatnonzero((gu * upper > 0) | (shop > 0))  # glass (its own noise) only where it shows
    iw, jw = np.floor((u[gw] + 0.5 * ww[gw]) / wp[gw]), np.floor((v[gw] - 0.3 * fh[gw]) / fh[gw])
    lit, tint = _cell(iw, jw, seed[gw], 2), _cell(iw, jw, seed[gw], 3)
    glass = _tone(_mix(c2[gw], np.array([[0.75, 0.65, 0.5]]), (lit > 0.7) * tint),
                  2.0 * (lit - 0.5) + 1.6 * fbm(pl[gw], seed[gw] + 11, 0.8, 3, fp[gw]) + 1.5 * g[gw])
    a[gw] = _mix(a[gw], glass, (gu * upper)[gw])
    a[gw] = _mix(a[gw], glass * 0.8, shop[gw])
    a = _mix(a, _tone(c * 0.45, 3.0 * g + 0.8 * stain), band(v, -1.0, 0.6, fp) * front)
    return np.where((ax == 1)[:, None], _tone(c * 0.6, 2.5 * g + stain), a)


def _pole(pl, nl, fp, o, sp, g):
    return _tone(sp.color[o], 1.5 * g + 0.6 * fbm(pl * [1, 0.3, 1], sp.tex_seed[o], 6.0, 2, fp))


def _car(pl, nl, fp, o, sp, g):
    u, h, ax = _face_uv(pl, nl)
    c, c2, seed = sp.color[o], sp.color2[o], sp.tex_seed[o]
    W, hb, hc, L = (sp.params[o, k] for k in range(4))
    x, z = pl[:, 0], pl[:, 2]
    a = _tone(c, 1.5 * g - 0.5 * band(h, -1, 0.5, fp) * np.clip(0.5 - g, 0, 1))  # paint, dirtier low down
    dark = np.full_like(a, 0.06)
    a = _mix(a, dark, band(h, 0.5, 0.57, fp) * (ax != 1))                      # trim line
    side = (ax == 0).astype(np.float64)
    wheel = (band(z, -L / 2 + 0.5, -L / 2 + 1.2, fp) + band(z, L / 2 - 1.2, L / 2 - 0.5, fp)) * band(h, -1, 0.62, fp)
    a = _mix(a, _tone(dark * (1 + 3 * band(h, 0.22, 0.4, fp))[:, None], g), side * wheel)
    end = (ax == 2).astype(np.float64)
    lamp = band(np.abs(x), W / 2 - 0.45, W / 2 - 0.1, fp) * band(h, hb - 0.35, hb - 0.15, fp) * end
    lamp_c = np.where((z > 0)[:, None], [[0.95, 0.9, 0.7]], [[0.8, 0.08, 0.05]])
    a = _mix(a, lamp_c, lamp)
    a = _mix(a, np.full_like(a, 0.92), band(x, -0.26, 0.26, fp) * band(h, 0.3, 0.42, fp) * end)
    # cabin: glass (reflections) with pillars; its roof is paint
    glass = _tone(c2, 2.0 * fbm(pl, seed + 9, 0.8, 3, fp) + 0.8 * g)
    pillar = np.where(ax == 0, pulse(u + 0.08, 1.1, 0.16, fp), band(np.abs(x), W * 0.43 - 0.12, 9, fp))
    cabin = ((h > hb + 1e-3) & (ax != 1)).astype(np.float64)
    return _mix(a, _mix(glass, a, pillar), cabin)


def _ped(pl, nl, fp, o, sp, g):
    _, v, ax = _face_uv(pl, nl)
    H, r = sp.params[o, 0], sp.params[o, 1]
    c, c2 = sp.color[o], sp.color2[o]
    torso = c * (1 - 0.4 * (r > 0.5) * pulse(v, 0.14, 0.06, fp))[:, None]
    a = _mix(c2, torso, band(v, 0.47 * H, 9, fp))
    a = _mix(a, np.array([[0.78, 0.58, 0.45]]) * np.ones_like(a), band(v, 0.85 * H, 9, fp))
    return _tone(a, 1.5 * g)


_SHADERS = {synthetic_scene.ROAD: _road, synthetic_scene.GROUND: _ground, synthetic_scene.PAVEMENT: _pavement, synthetic_scene.FACADE: _facade,
            synthetic_scene.POLE: _pole, synthetic_scene.CAR: _car, synthetic_scene.PED: _ped}
GRAIN = dict(freq=1.0, octaves=5, gain=0.7)  # the common grain `g` (see above)
GROUND_STRETCH = 0.5


def _sky(d, fpa):
    """Colour from the world direction alone (d (N, 3) unit); fpa: angular pixel footprint."""
    e = np.clip(-d[:, 1] / 0.5, 0, 1)
    base = _mix(np.array([[0.78, 0.84, 0.92]]) * np.ones_like(d), np.array([[0.32, 0.52, 0.85]]) * np.ones_like(d), e)
    cl = fbm(d * [1.0, 2.5, 1.0], 4242, 4.0, 4, fpa)
    return _mix(base, np.full_like(d, 0.96), 0.8 * np.clip((cl + 0.05) / 0.25, 0, 1))


# ---------------------------------------------------------------- geometry and ray casting
def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) float64 K^-1 [x, y, 1] for integer pixel centres (camera z = 1)."""
    Ki = np.linalg.inv(K)
    xs = np.arange(width, dtype=np.float64)[None, :, None]
    ys = np.arange(height, dtype=np.float64)[:, None, None]
    return xs * Ki[:, 0] + ys * Ki[:, 1] + Ki[:, 2]


def scene_triangles(spec: synthetic_scene.SceneSpec, t: float):
    """World-space triangle soup of frame t: (vertices (8m, 3) float32, triangles (12m, 3)
    uint32, triangle -> object index (12m,))."""
    R = spec.object_rotations()[spec.box_obj]
    corners = spec.box_center[:, None, :] + spec.box_half[:, None, :] * _CUBE[None]
    world = np.einsum("mij,mkj->mki", R, corners) + spec.object_positions(t)[spec.box_obj][:, None, :]
    tris = (np.arange(len(R)) * 8)[:, None, None] + _CUBE_T[None]
    return (world.reshape(-1, 3).astype(np.float32), tris.reshape(-1, 3).astype(np.uint32),
            np.repeat(spec.box_obj, 12))


def render_frame(spec: synthetic_scene.SceneSpec, t: int) -> Dict[str, np.ndarray]:
    """Renders frame t. Returns rgb (H, W, 3) uint8, depth (H, W) float32 metres z-depth
    (0 = sky), obj_id (H, W) uint16 (0 = sky, else object index + 1)."""
    import open3d as o3d  # imported here so a spec can be pickled into workers without it

    W, H = spec.width, spec.height
    T = spec.cam_to_world(t)
    d_cam = pixel_rays(spec.K, W, H).reshape(-1, 3)
    d_w = d_cam @ T[:3, :3].T
    verts, tris, tri_obj = scene_triangles(spec, t)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    rays = np.concatenate([np.broadcast_to(T[:3, 3], d_w.shape), d_w], 1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = ans["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    hi, mi = np.flatnonzero(hit), np.flatnonzero(~hit)
    obj = np.zeros(len(t_hit), np.int64)
    obj[hi] = tri_obj[ans["primitive_ids"].numpy()[hi]] + 1

    rgb = np.zeros((len(t_hit), 3))
    dn = d_w / np.linalg.norm(d_w, axis=1, keepdims=True)
    rgb[mi] = _sky(dn[mi], np.full(len(mi), 1.0 / spec.K[0, 0]))
    if len(hi):
        z = t_hit[hi].astype(np.float64)
        dnh = dn[hi]
        X = T[:3, 3] + z[:, None] * d_w[hi]
        n = ans["primitive_normals"].numpy()[hi].astype(np.float64)
        ndd = np.sum(n * dnh, 1)
        n *= -np.sign(ndd + 1e-12)[:, None]  # face the camera
        o = obj[hi] - 1
        # world -> object-local: undo the translation and the yaw (objects only rotate about y)
        c, sn = np.cos(spec.yaw)[o], np.sin(spec.yaw)[o]
        unyaw = lambda v: np.stack([c * v[:, 0] - sn * v[:, 2], v[:, 1], sn * v[:, 0] + c * v[:, 2]], 1)
        pl, nl = unyaw(X - spec.object_positions(t)[o]), unyaw(n)
        cos = np.abs(ndd)
        fp = z / spec.K[0, 0] / np.maximum(cos, 0.2)
        alb = np.zeros((len(z), 3))
        # on horizontal faces (road, verge, pavement) the grain is stretched along local z by
        # 1/GROUND_STRETCH, so that seen at a grazing angle it stays fine in both image directions;
        # its footprint in stretched coordinates is then the larger of the across-view one (z / f) and
        # the foreshortened one times the stretch
        flat = np.abs(nl[:, 1]) > 0.5
        pg = np.where(flat[:, None], pl * [1.0, 1.0, GROUND_STRETCH], pl)
        fpg = np.where(flat, np.maximum(z / spec.K[0, 0], fp * GROUND_STRETCH), fp)
        g = fbm(pg, spec.tex_seed[o] + 977, GRAIN["freq"], GRAIN["octaves"], fpg, GRAIN["gain"])
        for kind, shader in _SHADERS.items():
            sel = spec.kind[o] == kind
            if sel.any():
                alb[sel] = shader(pl[sel], nl[sel], fp[sel], o[sel], spec, g[sel])
        shade = AMBIENT + DIFFUSE * np.clip(n @ SUN, 0, None)
        rgb[hi] = alb * shade[:, None]
    depth = np.where(hit, t_hit, 0).astype(np.float32)
    return dict(rgb=np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8).reshape(H, W, 3),
                depth=depth.reshape(H, W), obj_id=obj.astype(np.uint16).reshape(H, W))


# ---------------------------------------------------------------- ground truth t -> t-1
def flow_to_previous(spec: synthetic_scene.SceneSpec, t: int, cur: Dict[str, np.ndarray], prev: Dict[str, np.ndarray],
                     rel_tol: float = 0.03):
    """GT optical flow of frame t to frame t-1 and occlusion, from the renders of both frames.

    flow (H, W, 2) float32 pixels: pixel u of t sits at u + flow in t-1 (its surface point moved
    by its object's velocity; sky: the point at infinity, rotation only).
    occlusion (H, W) bool: the point projects outside frame t-1 (or behind it), or frame t-1
    sees something else there: its inverse depth differs by more than rel_tol from the bilinear
    inverse depth of t-1 (exact on planes; used where all 4 neighbours show the same object) and
    from every neighbour that shows the same object.
    """
    W, H, K = spec.width, spec.height, spec.K
    T_cur, T_prev = spec.cam_to_world(t), spec.cam_to_world(t - 1)
    rays = pixel_rays(K, W, H).reshape(-1, 3)
    depth = cur["depth"].reshape(-1).astype(np.float64)
    obj = cur["obj_id"].reshape(-1).astype(np.int64)
    hit = depth > 0
    # world points (hits) / world directions (sky, w = 0) of frame t, moved back to time t-1
    Xh = np.where(hit[:, None], rays * depth[:, None], rays)
    Xw = Xh @ T_cur[:3, :3].T + hit[:, None] * T_cur[:3, 3]
    vel = np.vstack([np.zeros((1, 3)), spec.vel])[obj]
    Xw = Xw - vel * hit[:, None]
    Xp = (Xw - hit[:, None] * T_prev[:3, 3]) @ T_prev[:3, :3]
    zp = Xp[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = (Xp @ K.T)[:, :2] / zp[:, None]
    proj = np.where(zp[:, None] > 1e-9, proj, -1e6)
    uv = np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1).reshape(-1, 2)
    flow = (proj - uv).astype(np.float32)

    px, py = proj[:, 0], proj[:, 1]
    inside = (px >= 0) & (px <= W - 1) & (py >= 0) & (py <= H - 1) & (zp > 1e-9)
    x0 = np.clip(np.floor(px), 0, W - 2).astype(np.int64)
    y0 = np.clip(np.floor(py), 0, H - 2).astype(np.int64)
    ax, ay = np.clip(px - x0, 0, 1), np.clip(py - y0, 0, 1)
    dp = prev["depth"].astype(np.float64)
    inv_p = np.where(dp > 0, 1.0 / np.maximum(dp, 1e-9), 0.0)
    id_p = prev["obj_id"].astype(np.int64)
    with np.errstate(divide="ignore"):
        target = np.where(hit, 1.0 / np.where(zp > 0, zp, np.inf), 0.0)
    tol = rel_tol * target
    bil = np.zeros_like(target)
    same = np.ones(len(target), bool)
    vis_nb = np.zeros(len(target), bool)
    sky_nb = np.zeros(len(target), bool)
    for dy in (0, 1):
        for dx in (0, 1):
            w = (ax if dx else 1 - ax) * (ay if dy else 1 - ay)
            yy, xx = y0 + dy, x0 + dx
            inv_n, id_n = inv_p[yy, xx], id_p[yy, xx]
            bil += w * inv_n
            same &= id_n == obj
            vis_nb |= (id_n == obj) & (np.abs(inv_n - target) <= tol)
            sky_nb |= id_n == 0
    vis_hit = (same & (np.abs(bil - target) <= tol)) | vis_nb
    visible = inside & np.where(hit, vis_hit, sky_nb)
    return flow.reshape(H, W, 2), (~visible).reshape(H, W)
