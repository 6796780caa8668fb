"""Lift-off and tip-over: the ground pushes, it does not pull.

The force-angle measure gamma_i (eq 9-12) is the angle between the net non-support
force (with the moment's share, f*_i) and the contact vector p_i of tip-over axis i (the
contact line of leg i's wheels, along x). gamma_i <= 0 is a wrench the support could
only balance by pulling the other leg's wheels down: a tyre carries no tension, so those
wheels leave the ground and the body turns about edge i by an angle psi >= 0:

    I_i psi'' = -|f*_i| |p_i| sin(gamma_i - psi),   I_i = I_xx + M |p_i|^2,

the moment of the wrench about the edge, the body turned by psi about it (the force
fixed, the contact vector turned). psi = 0 with psi' < 0 is a landing (the wheels come
down, the rotation stops). The body tips over when psi passes the static tip angle, the
gamma_i of gravity alone at that step: its centre of mass is then beyond the edge and
gravity turns it further. The wrench is the simulated motion's (the body on all its
wheels): the run's series after a lift-off are those of a body held on the ground, and
the events say where that stops being true.
"""

from __future__ import annotations

import numpy as np

from ..robot.model import static_wrench, tipover_angles

EDGES = ("left", "right")  # tip-over axis 1 is leg 1's (left) contact line


def _edge_terms(f_r, eta_r, d1, d2, L: float):
    """|f*_i| |p_i| and |p_i| per step for axis i = 0 (leg 1, +x) and 1 (leg 2, -x)."""
    out = []
    for d, y, sign in ((d1, 0.5 * L, 1.0), (d2, -0.5 * L, -1.0)):
        p = np.column_stack([np.zeros_like(d), np.full_like(d, y), -d])
        a = np.array([sign, 0.0, 0.0])
        norm_p = np.linalg.norm(p, axis=1)
        f_star = f_r - np.outer(f_r @ a, a)
        f_star = f_star + np.cross(p / norm_p[:, None], np.outer(eta_r @ a, a)) / norm_p[:, None]
        out.append((np.linalg.norm(f_star, axis=1) * norm_p, norm_p))
    return out


def contact_events(t, l, R, f_r, eta_r, gamma1, gamma2, d1, d2, robot) -> dict:
    """The first lift-off and the tip-over (if any) of a simulated run: ``t``, ``l`` the
    steps, R (K, 3, 3) the body's rotations, f_r, eta_r the wrench (E^R), gamma1, gamma2
    the force angles, d1, d2 the legs (t_s below counts from the first step). Returns
    ``lift_off`` (None or t_s, l_m, wheels:
    the side that leaves the ground, edge: the side it turns about), ``lifted_s`` (time
    with wheels off the ground), ``tip_over`` (None or t_s, l_m, edge) and ``psi_max_deg``."""
    t = np.asarray(t, dtype=float)
    t = t - t[0] if t.size else t
    K = t.size
    L, M = robot.width_m, robot.mass_kg
    Ixx = robot.inertia_kg_m2[0]
    gammas = (np.asarray(gamma1), np.asarray(gamma2))
    terms = _edge_terms(np.asarray(f_r), np.asarray(eta_r), np.asarray(d1), np.asarray(d2), L)
    fs, fe = static_wrench(np.asarray(R), M)
    g_static = tipover_angles(fs, fe, d1, d2, L)[:2]
    out: dict = {"lift_off": None, "lifted_s": 0.0, "tip_over": None, "psi_max_deg": 0.0}
    psi = np.zeros(2)
    rate = np.zeros(2)
    dt = float(t[1] - t[0]) if K > 1 else 0.0
    lifted = 0
    for k in range(K):
        for i in (0, 1):
            up = psi[i] > 0.0 or gammas[i][k] < 0.0
            if not up:
                continue
            if out["lift_off"] is None:
                out["lift_off"] = {
                    "t_s": float(t[k]),
                    "l_m": float(l[k]),
                    "wheels": EDGES[1 - i],
                    "edge": EDGES[i],
                }
            moment, norm_p = terms[i][0][k], terms[i][1][k]
            inertia = Ixx + M * norm_p**2
            # Semi-implicit Euler over the step, the wrench held (the simulator's T).
            rate[i] += -dt * moment / inertia * np.sin(gammas[i][k] - psi[i])
            psi[i] += dt * rate[i]
            if psi[i] <= 0.0:  # landed: the wheels are down again
                psi[i], rate[i] = 0.0, 0.0
            out["psi_max_deg"] = max(out["psi_max_deg"], float(np.degrees(psi[i])))
            if psi[i] >= g_static[i][k] and out["tip_over"] is None:
                out["tip_over"] = {"t_s": float(t[k]), "l_m": float(l[k]), "edge": EDGES[i]}
        if (psi > 0.0).any() or min(gammas[0][k], gammas[1][k]) < 0.0:
            lifted += 1
        if out["tip_over"] is not None:
            break
    out["lifted_s"] = lifted * dt
    return out


def plant_events(t, l, ride: dict, R, d1, d2, robot, names) -> dict:
    """The contact events of the unilateral plant (robot.unilateral.ride), as it ran:
    ``lift_off`` (the first: t_s from the first step, l_m, ``wheels`` the names of those
    that left the ground then, ``edge`` the side the body turned about when a whole side
    lifted, else None), ``episodes`` (per wheel off the ground: wheel, t_s, l_m, until_s;
    None where it had not landed at the end), ``lifted_s`` (time with any wheel off),
    ``tip_over`` (None or t_s, l_m, edge: the first step at which one side's wheels all
    carry nothing and gravity alone would turn the body further about the other side's
    contact line, its static force angle at or below zero; or, edge front or rear, the
    rear or front wheels all off with the centre of mass beyond the other wheels' line),
    ``psi_max_deg`` (the largest
    roll of the wheels' plane off the terrain's while a wheel was off) and ``end``: the
    steps that count (up to the tip-over, or to where the integration stopped)."""
    t = np.asarray(t, dtype=float)
    t = t - t[0] if t.size else t
    K = t.size
    dt = float(t[1] - t[0]) if K > 1 else 0.0
    F = ride["force_n"]
    off = ride["off"]
    up = (off > 0.0) | ~(F > 0.0)  # off the ground during the step or at its start
    up[ride["steps"] :] = False
    xy = np.asarray(list(names), dtype=object)
    side_of = np.array(["left" in n for n in xy])  # True: leg 1's (left) wheels
    wx = np.asarray(ride["wheels_x_m"], dtype=float)
    front, rear = wx > 1e-9, wx < -1e-9
    # Each side or end whose wheels all lifting is a turn about the edge opposite.
    sides = ((side_of, "right"), (~side_of, "left"), (rear, "front"), (front, "rear"))
    beyond = _beyond_edges(ride, R, d1, d2, robot, front, rear)
    tip, end = _tip_over(t, l, min(K, ride["steps"]), F, sides, beyond)
    if tip is None:
        end = int(ride["steps"])
    up[end:] = False
    any_up = up.any(axis=1)
    roll_off = np.abs(ride["roll"]["q"][:end] - ride["terrain_roll"][:end])
    psi = float(np.degrees(np.nanmax(np.where(any_up[:end], roll_off, 0.0)))) if end else 0.0
    return {
        "lift_off": _first_lift(t, l, up, end, xy, sides),
        "episodes": _episodes(t, l, up, end, xy),
        "lifted_s": float(any_up[:end].sum() * dt),
        "tip_over": tip,
        "psi_max_deg": psi,
        "end": end,
    }


def _beyond_edges(ride: dict, R, d1, d2, robot, front, rear) -> dict:
    """Per edge (left, right, front, rear) and step: whether gravity alone would turn
    the body further about it (its static force angle at or below zero; for the front
    and rear, the centre of mass beyond the wheels' line)."""
    fs, fe = static_wrench(np.asarray(R), robot.mass_kg)
    with np.errstate(invalid="ignore"):  # NaN where the integration stopped
        g_static = tipover_angles(fs, fe, d1, d2, robot.width_m)[:2]
    # About the front or rear wheels (not an axis of the force-angle measure): the centre
    # of mass ahead of the front wheels' line with the rear ones all off the ground, or
    # behind the rear wheels' line with the front ones off; in the heading frame the
    # centre of mass is h_R (cos roll sin pitch) ahead of the plane's reference point,
    # a wheel at x on the plane x cos pitch.
    wx = np.asarray(ride["wheels_x_m"], dtype=float)
    pitch, roll = ride["pitch"]["q"], ride["roll"]["q"]
    x_cm = np.asarray(ride["h_r_m"]) * np.cos(roll) * np.sin(pitch)
    ahead = {
        "front": x_cm - (wx[front].max() if front.any() else np.inf) * np.cos(pitch),
        "rear": (wx[rear].min() if rear.any() else -np.inf) * np.cos(pitch) - x_cm,
    }
    with np.errstate(invalid="ignore"):
        return {
            "left": g_static[0] <= 0.0,
            "right": g_static[1] <= 0.0,
            "front": ahead["front"] >= 0.0,
            "rear": ahead["rear"] >= 0.0,
        }


def _tip_over(t, l, steps: int, F, sides, beyond: dict):
    """The first step at which one side's (or end's) wheels all carry nothing and the
    body is beyond the edge opposite: (t_s, l_m, edge) and the steps that count up to
    it; (None, None) when the body never tips over."""
    for k in range(steps):
        for lifted, edge in sides:
            if not lifted.any() or (F[k, lifted] > 0.0).any():
                continue
            if beyond[edge][k]:
                return {"t_s": float(t[k]), "l_m": float(l[k]), "edge": edge}, k + 1
    return None, None


def _first_lift(t, l, up, end: int, xy, sides) -> dict | None:
    """The first lift-off: t_s, l_m, the wheels off the ground then, and the edge the
    body turned about when a whole side lifted during that first episode (else None)."""
    any_up = up.any(axis=1)
    if not any_up.any():
        return None
    k = int(np.flatnonzero(any_up)[0])
    wheels = [str(xy[i]) for i in np.flatnonzero(up[k])]
    # A whole side off during the first episode: the edge the body turned about.
    run = k
    while run < end and any_up[run]:
        run += 1
    about: str | None = None
    for lifted, name in sides:
        if about is None and lifted.any() and up[k:run][:, lifted].all(axis=1).any():
            about = name
    return {"t_s": float(t[k]), "l_m": float(l[k]), "wheels": wheels, "edge": about}


def _episodes(t, l, up, end: int, xy) -> list[dict]:
    """Each wheel's stretches off the ground up to ``end``: wheel, t_s, l_m, until_s
    (None where it had not landed at the end), in time order."""
    episodes = []
    for i in range(up.shape[1]):
        col = np.concatenate([[False], up[:end, i], [False]])
        starts = np.flatnonzero(~col[:-1] & col[1:])
        stops = np.flatnonzero(col[:-1] & ~col[1:])
        for a, b in zip(starts, stops, strict=True):
            episodes.append(
                {
                    "wheel": str(xy[i]),
                    "t_s": float(t[a]),
                    "l_m": float(l[a]),
                    "until_s": float(t[b]) if b < end else None,
                }
            )
    episodes.sort(key=lambda e: (e["t_s"], e["wheel"]))
    return episodes
