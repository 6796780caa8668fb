"""The body on its tyres: heave, roll and pitch derived from the wheels (configs/aamr.toml
``[tyres]``), for ``[contact] model = "tyres"``.

Each wheel i at (x_i, y_i) from the centre of mass (the footprint's reference point,
x forward, y left) is a vertical spring k_i and a viscous damper c_i in parallel (the
tyre carries the body directly, no suspension). A small motion q = (h, roll, pitch) of
the body relative to the terrain plane deflects wheel i by a_i . q, a_i = (1, y_i, -x_i).
About the centre of mass at height h* (robot.h_star_m) above the plane, with the tyres
laterally rigid (the body turns about the wheels' contact line):

    M_q q'' + C (q' - q_t') + K (q - q_t) - G q = 0,
    K = sum k_i a_i a_i^T,  C = sum c_i a_i a_i^T,  G = diag(0, M g h*, M g h*),
    M_q = diag(M, I_xx + M h*^2, I_yy + M h*^2),

q_t the terrain plane. Gravity's -M g h* (the body's weight acting at h* over a tilted
contact line) softens roll and pitch: the stiffness of a tilt is K_jj - M g h*, and on
a tilted plane the body leans beyond it by the static gain K_jj / (K_jj - M g h*).
Each degree of freedom is the diagonal of these matrices; the off-diagonal terms (the
coupling, zero for wheels symmetric about the centre of mass, as the default footprint)
are reported, not simulated.

The contact patch follows from each wheel's static deflection delta_i = F_i / k_i under
its share F_i of M g: 2 sqrt(2 R delta_i) (the chord of the unloaded radius R at depth
delta_i).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_N_KG = 9.81
MODES = ("heave", "roll", "pitch")


@dataclass(frozen=True)
class Mode:
    """One degree of freedom on the tyres: natural frequency (Hz), damping ratio, the
    static gain of the terrain's motion (1 for heave; K_jj / (K_jj - M g h*) for a tilt)
    and gravity's share of the spring stiffness beta = M g h* / K_jj (0 for heave)."""

    f_hz: float
    zeta: float
    gain: float = 1.0
    beta: float = 0.0


@dataclass(frozen=True)
class TyreModes:
    """What the tyres give the body (see the module's docstring)."""

    modes: dict
    # Tuples (comparable, hashable), the matrices by rows:
    stiffness: tuple  # K (3, 3): N/m, N/rad, N m/rad
    damping: tuple  # C (3, 3)
    gravity: tuple  # G (3, 3)
    mass: tuple  # M_q (3, 3)
    loads_n: tuple  # static load per wheel on level ground
    deflection_m: tuple  # static deflection per wheel
    patch_m: float  # mean contact patch length 2 sqrt(2 R delta)
    coupled_hz: tuple  # the coupled undamped frequencies (ascending)
    coupling: float  # max |K'_ij| / sqrt(K'_ii K'_jj) off the diagonal, K' = K - G
    # Per wheel, for the unilateral plant (robot.unilateral):
    wheels_xy_m: tuple = ()  # (x_i, y_i) from the centre of mass
    wheel_k_n_m: tuple = ()  # k_i
    wheel_c_n_s_m: tuple = ()  # c_i


class TyreError(ValueError):
    """The tyres cannot carry the body as stated (a message naming the key)."""


def _per_wheel(value, n: int, key: str) -> np.ndarray:
    v = np.atleast_1d(np.asarray(value, dtype=float))
    if v.size == 1:
        return np.full(n, float(v[0]))
    if v.size != n:
        raise TyreError(
            f"tyres.{key}: {v.size} values for the footprint's {n} wheels (give one value "
            "for every wheel, or one per wheel in footprint.wheels_xy_m's order)"
        )
    return v


def tyre_modes(robot, footprint, tyres) -> TyreModes:
    """The modes of the body (robot: mass_kg, inertia_kg_m2, h_star_m) on the wheels
    of ``footprint`` (wheels_xy_m) with ``tyres`` (stiffness_n_m, damping_n_s_m,
    unloaded_radius_m). Raises :class:`TyreError` where the body would tip over at rest
    (a tilt stiffness K_jj - M g h* <= 0) or a mode is not underdamped."""
    xy = np.asarray(footprint.wheels_xy_m, dtype=float)
    n = len(xy)
    k = _per_wheel(tyres.stiffness_n_m, n, "stiffness_n_m")
    c = _per_wheel(tyres.damping_n_s_m, n, "damping_n_s_m")
    a = np.column_stack([np.ones(n), xy[:, 1], -xy[:, 0]])
    K = np.einsum("i,ij,ik->jk", k, a, a)
    C = np.einsum("i,ij,ik->jk", c, a, a)
    M, h = float(robot.mass_kg), float(robot.h_star_m)
    I = np.asarray(robot.inertia_kg_m2, dtype=float)
    mgh = M * G_N_KG * h
    G = np.diag([0.0, mgh, mgh])
    Mq = np.diag([M, I[0] + M * h * h, I[1] + M * h * h])
    Kp = K - G
    modes = _modes(K, C, G, Mq, mgh)
    loads, defl, patch = _static_contact(K, k, a, xy, M, float(tyres.unloaded_radius_m))
    s = 1.0 / np.sqrt(np.diag(Mq))
    coupled = np.sort(np.sqrt(np.clip(np.linalg.eigvalsh(s[:, None] * Kp * s[None, :]), 0, None)))
    dk = np.sqrt(np.diag(Kp))
    off = np.abs(Kp) / np.outer(dk, dk)
    np.fill_diagonal(off, 0.0)
    return TyreModes(
        modes=modes,
        stiffness=_rows(K),
        damping=_rows(C),
        gravity=_rows(G),
        mass=_rows(Mq),
        loads_n=tuple(float(v) for v in loads),
        deflection_m=tuple(float(v) for v in defl),
        patch_m=patch,
        coupled_hz=tuple(float(v) / (2.0 * math.pi) for v in coupled),
        coupling=float(off.max()),
        wheels_xy_m=_rows(xy),
        wheel_k_n_m=tuple(float(v) for v in k),
        wheel_c_n_s_m=tuple(float(v) for v in c),
    )


def _rows(A) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in A)


def _modes(K, C, G, Mq, mgh: float) -> dict[str, Mode]:
    """Each mode's frequency, damping ratio, static gain and gravity's share from the
    diagonal of the stiffness K, damping C, gravity G and mass Mq; :class:`TyreError`
    where the body tips over at rest (K_jj - M g h* <= 0) or a mode is not underdamped."""
    Kp = K - G
    modes = {}
    for j, name in enumerate(MODES):
        if Kp[j, j] <= 0.0:
            raise TyreError(
                f"tyres.stiffness_n_m: the body tips over at rest in {name}: the tyres' "
                f"{name} stiffness {K[j, j]:.4g} N m/rad is not more than gravity's "
                f"M g h* = {mgh:.4g} N m/rad (stiffer tyres or wheels further apart)"
            )
        w = math.sqrt(Kp[j, j] / Mq[j, j])
        zeta = C[j, j] / (2.0 * math.sqrt(Kp[j, j] * Mq[j, j]))
        if not 0.0 < zeta < 1.0:
            raise TyreError(
                f"tyres.damping_n_s_m: the {name} mode's damping ratio is {zeta:.3g}; "
                "the contact model needs an underdamped mode (0 < ratio < 1)"
            )
        modes[name] = Mode(w / (2.0 * math.pi), zeta, K[j, j] / Kp[j, j], G[j, j] / K[j, j])
    return modes


def _static_contact(K, k, a, xy, M: float, R: float):
    """(loads N, deflections m, patch m) of the wheels at rest on level ground: K d =
    (M g, 0, 0), F_i = k_i a_i . d, the patch the mean chord 2 sqrt(2 R defl) of the
    tyres of unloaded radius R; :class:`TyreError` where a wheel carries no load or a
    tyre is flat."""
    # Static loads on level ground: K d = (M g, 0, 0), F_i = k_i a_i . d.
    d = np.linalg.solve(K, np.array([M * G_N_KG, 0.0, 0.0]))
    loads = k * (a @ d)
    if (loads <= 0.0).any():
        i = int(np.argmin(loads))
        raise TyreError(
            f"footprint.wheels_xy_m: wheel {i} at {xy[i].tolist()} carries no load at rest "
            "(the centre of mass is outside the wheels' support)"
        )
    defl = loads / k
    if (defl >= R).any():
        raise TyreError(
            f"tyres.stiffness_n_m: a static deflection of {defl.max():.3g} m reaches the "
            f"unloaded radius {R:g} m (the tyre is flat)"
        )
    patch = float(np.mean(2.0 * np.sqrt(2.0 * R * defl)))
    return loads, defl, patch


def describe(tm: TyreModes) -> list[str]:
    """The derived modes as lines of text (for `aamr config show`)."""
    out = [
        f"{name}: {m.f_hz:.3g} Hz, damping ratio {m.zeta:.3g}"
        + (f", static gain {m.gain:.3g}" if name != "heave" else "")
        for name, m in tm.modes.items()
    ]
    out.append(
        "static deflection "
        + ", ".join(f"{1000 * v:.3g}" for v in tm.deflection_m)
        + f" mm; contact patch {tm.patch_m:.3g} m"
    )
    out.append(
        "coupled frequencies "
        + ", ".join(f"{v:.3g}" for v in tm.coupled_hz)
        + f" Hz; coupling {tm.coupling:.3g} (0: heave, roll and pitch independent)"
    )
    return out
