"""The true wheel contacts and terrain planes theta(l) of a synthetic world.

This is the ground truth that the model stage's estimate is scored against, so it
shares no code with that stage (the design contract: "its own contact solver on the true
surface"): nothing here imports ``aamr_pipeline.model`` or the plane-angle helpers of
``aamr_pipeline.frames``, and the surface is the analytic height function itself,
evaluated where it is needed, never a grid or an interpolant of one.

A wheel is a disc of radius r and width w whose axle is across the heading: it rests
on the highest ground under it, its centre at

    max over u in [-r, r], v in [-w/2, w/2] of  z(p + u e_heading + v e_left) + sqrt(r^2 - u^2)

and its contact height is that centre height minus r. The maximum is found by brute
force on a dense (u, v) lattice of the disc's footprint, then each of the best few
local maxima of the lattice is refined by a pattern search (a 3 x 3 stencil that moves
uphill and is halved when it cannot). On a surface with a continuous slope (every
TerrainModel: planes, cosines, Gaussians, smoothstep and rounded banks) whose humps
are wider than the lattice step, the contact is exact to well under a micrometre; an
edge across or along the heading (a step, a trench, a kerb) is approached to within
the final stencil step (about 1 um). An edge or a kink oblique to the wheel's axes can
stop the climb short, at worst by the lattice's own error (about 0.1 mm for a 5 mm
step). Every value returned is the surface's at a point of the footprint, so a contact
is never above the true one.

The plane through the W contacts is the least-squares z = a x' + b y' + c in the
heading frame at the reference point (x' forward, y' left), n' = (-a, -b, 1)/|.|,
and theta(l) = [h, roll, pitch] with (docs/conventions.md, terrain plane)

    roll = atan2(-n_y', sqrt(n_x'^2 + n_z'^2)),  pitch = atan2(n_x', n_z'),  h = c.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A vectorised surface z = height(x, y) (ENU m, float64 arrays of any one shape)."""

# Defaults: lattice steps of at most 5 mm along the heading and 5 cm across the tyre
# (both edges and the middle of a 10 cm tyre); of the 3 best local maxima of the
# lattice, those within 1 mm of the best node are refined; the stencil starts at 2.5 mm
# and is halved 12 times (down to about 1.2 um). On the soergel lane the contacts agree
# with a 0.25 x 1 mm lattice (refined the same way) to 2e-12 m, at about 0.6 ms of CPU
# per wheel and pose.
DU_M = 0.005
DV_M = 0.05
CANDIDATES = 3
MARGIN_M = 0.001
HALVINGS = 12
BLOCK_POINTS = 1_000_000


@dataclass(frozen=True)
class TrueContacts:
    """Per reference pose and wheel, each (N, W): the wheel centre's ground position
    (x, y, ENU m), the contact height z (the disc's lowest point, m), where the disc
    touches the ground in the wheel frame (u along the heading, v to the left, m) and
    whether the surface was defined (finite) over the whole footprint."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    u: np.ndarray
    v: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class TruePlanes:
    """theta(l) of the footprint at N reference poses, each (N,): h (m), roll and pitch
    (rad), the unit normal in ENU (nx, ny, nz) and validity (every wheel's contact
    defined). Invalid planes hold NaN."""

    h: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    nz: np.ndarray
    valid: np.ndarray


def footprint_lattice(radius_m: float, width_m: float, du_m: float = DU_M, dv_m: float = DV_M):
    """The brute-force lattice of a wheel's footprint: u (n_u,) along the heading,
    odd in number so u = 0 (the disc's lowest point) is on it, and v (n_v,) across the
    tyre, both edges included (n_v = 1, v = 0, for a zero width)."""
    n_u = int(np.ceil(2.0 * radius_m / du_m)) + 1
    n_u += 1 - n_u % 2
    u = np.linspace(-radius_m, radius_m, n_u)
    if width_m > 0.0:
        n_v = max(2, int(np.ceil(width_m / dv_m)) + 1)
        v = np.linspace(-0.5 * width_m, 0.5 * width_m, n_v)
    else:
        v = np.zeros(1)
    return u, v


def disc_lift(u, radius_m: float):
    """How high above ground that it touches at u along the heading (m) a disc of radius
    ``radius_m`` has its centre: sqrt(r^2 - u^2)."""
    u = np.asarray(u, dtype=float)
    return np.sqrt(np.maximum(radius_m * radius_m - u * u, 0.0))


def wheel_centres(x, y, yaw, wheels_xy_m):
    """ENU positions (N, W) of the wheels at reference poses (x, y, yaw) (N,), from
    their heading-frame offsets (W, 2)."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    w = np.asarray(wheels_xy_m, dtype=float).reshape(-1, 2)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return x[:, None] + c * w[:, 0] - s * w[:, 1], y[:, None] + s * w[:, 0] + c * w[:, 1]


def true_wheel_contacts(
    height: HeightFn,
    x,
    y,
    yaw,
    wheels_xy_m,
    radius_m: float,
    width_m: float,
    *,
    du_m: float = DU_M,
    dv_m: float = DV_M,
    candidates: int = CANDIDATES,
    margin_m: float = MARGIN_M,
    halvings: int = HALVINGS,
    block_points: int = BLOCK_POINTS,
) -> TrueContacts:
    """Where every wheel rests on the surface ``height`` at every reference pose.

    x, y, yaw: (N,) reference positions (ENU m) and headings (rad); wheels_xy_m: (W, 2)
    wheel offsets in the heading frame; radius_m, width_m: the wheel disc. Poses are
    processed in blocks of about ``block_points`` surface evaluations (memory stays
    bounded for any N). See the module docstring for the method.
    """
    if radius_m <= 0.0 or width_m < 0.0:
        raise ValueError(f"wheel radius must be > 0 and width >= 0, got {radius_m}, {width_m}")
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    cx, cy = wheel_centres(x, y, yaw, wheels_xy_m)
    n, w = cx.shape
    u, v = footprint_lattice(radius_m, width_m, du_m, dv_m)
    k = max(1, min(candidates, u.size * v.size))
    out = {name: np.empty((n, w)) for name in ("z", "u", "v")}
    valid = np.empty((n, w), dtype=bool)
    block = max(1, block_points // (w * u.size * v.size))
    for a in range(0, n, block):
        b = min(n, a + block)
        z, tu, tv, ok = _block_contacts(
            height, cx[a:b], cy[a:b], yaw[a:b], u, v, radius_m, width_m, k, margin_m, halvings
        )
        out["z"][a:b], out["u"][a:b], out["v"][a:b], valid[a:b] = z, tu, tv, ok
    return TrueContacts(cx, cy, out["z"], out["u"], out["v"], valid)


def _block_contacts(height, cx, cy, yaw, u, v, radius_m, width_m, k, margin_m, halvings):
    """Contacts of a block of poses: (contact z, touch u, touch v, valid), each (nb, W)."""
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    f, ok = _lattice_heights(height, cx, cy, cos, sin, u, v, radius_m)
    idx, cand_f, keep = _candidates(f, ok, k, margin_m)
    wi, wj, kk = np.nonzero(keep)
    iu, iv = np.divmod(idx[wi, wj, kk], v.size)
    tu, tv, tf = _refine(
        height,
        cx[wi, wj],
        cy[wi, wj],
        cos[wi, 0],
        sin[wi, 0],
        u[iu],
        v[iv],
        cand_f[wi, wj, kk],
        u,
        v,
        radius_m,
        width_m,
        halvings,
    )
    nb, w = cx.shape
    top = np.full((nb, w, idx.shape[-1]), -np.inf)
    top_u = np.zeros(top.shape)
    top_v = np.zeros(top.shape)
    top[wi, wj, kk], top_u[wi, wj, kk], top_v[wi, wj, kk] = tf, tu, tv
    j = np.argmax(top, axis=-1)[..., None]
    zc = np.take_along_axis(top, j, axis=-1)[..., 0] - radius_m
    touch_u = np.take_along_axis(top_u, j, axis=-1)[..., 0]
    touch_v = np.take_along_axis(top_v, j, axis=-1)[..., 0]
    nan = np.where(ok, 0.0, np.nan)
    return zc + nan, touch_u + nan, touch_v + nan, ok


def _lattice_heights(height, cx, cy, cos, sin, u, v, radius_m):
    """Brute force on the lattice: f (nb, W, n_u, n_v), the centre height if the disc
    touched the ground at that node (-inf off the surface), and whether each wheel's
    lattice is all on it (nb, W)."""
    uu, vv = u[:, None], v[None, :]
    c4, s4 = cos[..., None, None], sin[..., None, None]
    px = cx[..., None, None] + c4 * uu - s4 * vv
    py = cy[..., None, None] + s4 * uu + c4 * vv
    f = height(px, py) + disc_lift(u, radius_m)[:, None]
    ok = np.isfinite(f).all(axis=(-2, -1))
    f = np.where(np.isfinite(f), f, -np.inf)
    return f, ok


def _candidates(f, ok, k, margin_m):
    """The k best lattice nodes that are local maxima (8-neighbourhood) and within
    margin_m of the wheel's best node. A second hump whose top falls between nodes can
    be the higher one; it is refined too. Returns (flat node indices, their f, which
    to refine), each (nb, W, k)."""
    nb, w, n_u, n_v = f.shape
    pad = np.pad(f, [(0, 0), (0, 0), (1, 1), (1, 1)], constant_values=-np.inf)
    peak = np.ones(f.shape, dtype=bool)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            if du or dv:
                peak &= f >= pad[..., 1 + du : 1 + du + n_u, 1 + dv : 1 + dv + n_v]
    flat_f = f.reshape(nb, w, n_u * n_v)
    ranked = np.where(peak.reshape(flat_f.shape), flat_f, -np.inf)
    if k < ranked.shape[-1]:
        idx = np.argpartition(-ranked, k - 1, axis=-1)[..., :k]
    else:
        idx = np.broadcast_to(np.arange(ranked.shape[-1]), ranked.shape)
    cand_f = np.take_along_axis(ranked, idx, axis=-1)
    best = flat_f.max(axis=-1, keepdims=True)
    keep = np.isfinite(cand_f) & (cand_f >= best - margin_m)
    # The best node is a local maximum of the lattice, so every wheel keeps one.
    keep |= (cand_f == best) & ok[..., None]
    return idx, cand_f, keep


# The 3 x 3 stencil without its centre, in units of its step; a climb ends after this
# many stencils at most (a lower bound on the contact, as every point is the surface's).
MAX_STENCILS = 200
_STENCIL_U = np.array([-1.0, -1.0, -1.0, 0.0, 0.0, 1.0, 1.0, 1.0])
_STENCIL_V = np.array([-1.0, 0.0, 1.0, -1.0, 1.0, -1.0, 0.0, 1.0])


def _refine(height, cx, cy, cos, sin, bu, bv, bf, u, v, radius_m, width_m, halvings):
    """Climb from lattice nodes (bu, bv), values bf (M,), by pattern search: the 3 x 3
    stencil around the best point so far, clamped to the footprint, moves to its best
    point when that is higher and is halved when none is; it stops after ``halvings``
    halvings. The stencil starts square, at half the step along (the best node of a
    lattice is within half a step of its hump's top, for a hump wider than the step):
    a stencil as long across as the lattice's step there would stall on a ridge running
    diagonally to it, where a square one moves up along it.
    Returns the best (u, v, f) found, each (M,)."""
    m = bu.size
    bu, bv, bf = bu.copy(), bv.copy(), bf.copy()
    step_u = np.full(m, 0.5 * (u[1] - u[0]))
    step_v = step_u.copy() if v.size > 1 else np.zeros(m)
    left = np.full(m, halvings)
    half_w = 0.5 * width_m
    active = np.arange(m)
    for _ in range(MAX_STENCILS):
        if active.size == 0:
            break
        a = active
        tu = np.clip(bu[a, None] + step_u[a, None] * _STENCIL_U, -radius_m, radius_m)
        tv = np.clip(bv[a, None] + step_v[a, None] * _STENCIL_V, -half_w, half_w)
        ca, sa = cos[a, None], sin[a, None]
        tf = height(cx[a, None] + ca * tu - sa * tv, cy[a, None] + sa * tu + ca * tv)
        tf = np.where(np.isfinite(tf), tf + disc_lift(tu, radius_m), -np.inf)
        j = np.argmax(tf, axis=-1)[:, None]
        new = np.take_along_axis(tf, j, axis=-1)[:, 0]
        up = new > bf[a]
        moved = a[up]
        bu[moved] = np.take_along_axis(tu, j, axis=-1)[up, 0]
        bv[moved] = np.take_along_axis(tv, j, axis=-1)[up, 0]
        bf[moved] = new[up]
        stay = a[~up]
        step_u[stay] *= 0.5
        step_v[stay] *= 0.5
        left[stay] -= 1
        active = a[left[a] > 0]
    return bu, bv, bf


def least_squares_planes(wheels_xy_m, contact_z):
    """The planes z = a x' + b y' + c (heading frame) that best fit, in least squares,
    the contact heights ``contact_z`` (N, W) of the wheels at heading-frame offsets
    ``wheels_xy_m`` (W, 2). Returns a, b, c, each (N,) (NaN where a contact is NaN).

    Solved by ``numpy.linalg.lstsq`` with the N poses as right-hand sides (the design
    is the same for every pose); it needs three wheels not on one line.
    """
    wheels = np.asarray(wheels_xy_m, dtype=float).reshape(-1, 2)
    z = np.atleast_2d(np.asarray(contact_z, dtype=float))
    design = np.column_stack([wheels[:, 0], wheels[:, 1], np.ones(len(wheels))])
    if np.linalg.matrix_rank(design) < 3:
        raise ValueError("a plane needs three wheels that are not on one line")
    finite = np.isfinite(z).all(axis=1)
    coef, *_ = np.linalg.lstsq(design, np.where(finite[:, None], z, 0.0).T, rcond=None)
    nan = np.where(finite, 0.0, np.nan)
    return coef[0] + nan, coef[1] + nan, coef[2] + nan


def plane_attitude(a, b):
    """Unit normal (heading frame), roll and pitch of planes z = a x' + b y' + c.

    n' = (-a, -b, 1) / |(-a, -b, 1)|, roll = atan2(-n_y', sqrt(n_x'^2 + n_z'^2)),
    pitch = atan2(n_x', n_z') (docs/conventions.md: roll > 0 lifts the left side, pitch > 0
    lowers the nose). Returns (nx', ny', nz', roll, pitch), each shaped like a.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    norm = np.sqrt(a * a + b * b + 1.0)
    nx, ny, nz = -a / norm, -b / norm, 1.0 / norm
    roll = np.arctan2(-ny, np.sqrt(nx * nx + nz * nz))
    pitch = np.arctan2(nx, nz)
    return nx, ny, nz, roll, pitch


def true_planes(
    height: HeightFn,
    x,
    y,
    yaw,
    wheels_xy_m,
    radius_m: float,
    width_m: float,
    **solver,
) -> tuple[TruePlanes, TrueContacts]:
    """theta(l) = [h, roll, pitch] of the footprint at reference poses (x, y, yaw)
    (N,) on the surface ``height``: exact contacts (:func:`true_wheel_contacts`, whose
    keyword options ``solver`` passes on), least-squares plane, its attitude; the
    normal is returned in ENU (rotated by the heading about z)."""
    yaw = np.atleast_1d(np.asarray(yaw, dtype=float))
    contacts = true_wheel_contacts(height, x, y, yaw, wheels_xy_m, radius_m, width_m, **solver)
    a, b, c = least_squares_planes(wheels_xy_m, contacts.z)
    nx_h, ny_h, nz, roll, pitch = plane_attitude(a, b)
    valid = contacts.valid.all(axis=1) & np.isfinite(c)
    cos, sin = np.cos(yaw), np.sin(yaw)

    def keep(q):
        return np.where(valid, q, np.nan)

    planes = TruePlanes(
        h=keep(c),
        roll=keep(roll),
        pitch=keep(pitch),
        nx=keep(cos * nx_h - sin * ny_h),
        ny=keep(sin * nx_h + cos * ny_h),
        nz=keep(nz),
        valid=valid,
    )
    return planes, contacts
