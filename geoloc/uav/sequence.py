"""Flights as trajectories: each flight's frames smoothed together, so that a frame too degraded to align alone
is placed by its neighbours, and a wrong single-frame centre is recognised and overruled.

Model, per flight, in a local tangent plane (azimuthal equidistant about the flight's first position, metres
east/north). The state is the camera's ground position ``p`` and velocity (constant velocity, white-noise
acceleration of spectral density ``q``) and the camera's height ``h`` above ground (constant). A frame's view
centre, where its optical axis meets the ground, is ``p + h·a + h·ε``: ``a`` the offset per metre of height that
its recorded roll, pitch and yaw give, ``ε`` the error of that attitude (``attitude_sigma_deg``; a frame without
roll/pitch has ``a = 0`` and ``tilt_sigma_deg``). What is observed:

- the frame's single-frame centre, with the 2×2 covariance of its 95 % ellipse (the homography's fit), never
  tighter than ``min_sigma_px`` of a tile pixel (the reference's own resampling and geolocation error);
- the GPS, a measurement of ``p`` with ``gps_sigma_m`` per axis (a consumer receiver);
- the recorded altitude, a weak prior on ``h`` (its own size as standard deviation).

A Kalman filter and Rauch–Tung–Striebel smoother give every frame's state; ``q`` is the maximum-likelihood value
of the flight's own innovations. Outliers go by data snooping: each measurement's normalized residual against
the smoothed state (its leave-one-out Mahalanobis distance) is tested against the χ² gate ``gate``; the worst
(a local maximum along the flight) are dropped and the flight smoothed again, until none fails. A frame's
smoothed view centre is its leave-one-out prediction fused with its own centre when that was kept
(``placed_by = "frame"``), else the prediction alone (``"sequence"``); its 95 % radius holds the whole 95 %
ellipse. Frames are ordered by capture time when every frame has one, else by id, else by key; the time step is
seconds, else the id difference, else 1.
"""

from __future__ import annotations

import dataclasses
import math
from datetime import datetime
from typing import Iterable

import numpy as np
from pyproj import Transformer

from geoloc.config.frozen import FrozenConfig, setting

CHI2_2_95 = -2.0 * math.log(0.05)  # χ² quantile, 2 degrees of freedom
#: The process-noise densities the likelihood is evaluated at (m²/t³, t the time step's unit), 4 per decade.
Q_GRID = 10.0 ** np.arange(-4.0, 6.01, 0.25)
MAX_ROUNDS = 30
_DIFFUSE = 1e8  # m², (m/t)²: the initial position's and velocity's variance


@dataclasses.dataclass(frozen=True)
class SequenceConfig(FrozenConfig):
    """``[sequence]``: the flight smoother (see the module docstring); every value from the sensors' specs."""

    enabled: bool = True
    gps_sigma_m: float = setting(10.0, gt=0)  # per axis, 1σ: a consumer GNSS receiver with multipath
    attitude_sigma_deg: float = setting(1.0, ge=0, lt=45)  # 1σ of a recorded roll/pitch (consumer IMU)
    tilt_sigma_deg: float = setting(5.0, ge=0, lt=45)  # 1σ of the tilt of a frame without recorded attitude
    min_sigma_px: float = setting(0.5, ge=0)  # floor of a centre's 1σ per axis, in tile pixels
    gate: float = setting(0.999, gt=0, lt=1)  # χ² probability a kept measurement's residual stays below


@dataclasses.dataclass
class Flight:
    """One flight's observations in order, local metres. NaN rows: no such observation for that frame."""

    t: np.ndarray  # (n,) time of each frame
    centre: np.ndarray  # (n, 2) single-frame view centres
    centre_cov: np.ndarray  # (n, 2, 2) their covariance (fit and floor)
    gps: np.ndarray  # (n, 2)
    gps_var: float
    offset: np.ndarray  # (n, 2) view-centre offset per metre of height (a)
    offset_var: np.ndarray  # (n,) per-axis variance of h·ε (m²)
    height: tuple[float, float]  # prior mean and variance of h

    @property
    def n(self) -> int:
        return len(self.t)


@dataclasses.dataclass
class Track:
    """The smoothed view centres (n, 2) and covariances (n, 2, 2); ``kept``: the frame's own centre was used;
    ``q`` the process noise chosen, ``height`` the smoothed camera height."""

    centre: np.ndarray
    cov: np.ndarray
    kept: np.ndarray
    q: float
    height: float

    @property
    def radius_95(self) -> np.ndarray:
        return np.sqrt(CHI2_2_95 * np.clip(np.linalg.eigvalsh(self.cov)[:, -1], 0, None))


def view_offset(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """(east, north) offset of the view centre from the camera's ground position per metre of height, in the
    frames' convention (yaw clockwise from north, positive pitch forward, positive roll to the left)."""
    r, p, y = map(math.radians, (roll_deg, pitch_deg, yaw_deg))
    e, n = -math.tan(r) / math.cos(p), math.tan(p)  # image top to the north
    return np.array([e * math.cos(y) + n * math.sin(y), -e * math.sin(y) + n * math.cos(y)])


def _matrices(dt: float, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The transition (5, 5) and the process noise (G, 5, 5) of a step ``dt`` for each density ``q`` (G,)."""
    F = np.eye(5)
    F[0, 2] = F[1, 3] = dt
    block = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Q = np.zeros((len(q), 5, 5))
    for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)):
        Q[:, 2 * i, 2 * j] = Q[:, 2 * i + 1, 2 * j + 1] = q * block[i, j]
    return F, Q


def _blocks(f: Flight, use: np.ndarray, k: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The measurements of frame ``k`` still in use: (z (2,), H (2, 5), R (2, 2)) each."""
    out = []
    if use[k, 0]:
        H = np.zeros((2, 5))
        H[0, 0] = H[1, 1] = 1.0
        H[:, 4] = f.offset[k]
        out.append((f.centre[k], H, f.centre_cov[k] + f.offset_var[k] * np.eye(2)))
    if use[k, 1]:
        H = np.zeros((2, 5))
        H[0, 0] = H[1, 1] = 1.0
        out.append((f.gps[k], H, f.gps_var * np.eye(2)))
    return out


def _start(f: Flight, G: int) -> tuple[np.ndarray, np.ndarray]:
    seen = np.vstack([f.gps[np.isfinite(f.gps[:, 0])], f.centre[np.isfinite(f.centre[:, 0])]])
    x = np.zeros((G, 5))
    x[:, :2] = seen[0] if len(seen) else 0.0
    x[:, 4] = f.height[0]
    P = np.zeros((G, 5, 5))
    P[:, [0, 1, 2, 3], [0, 1, 2, 3]] = _DIFFUSE
    P[:, 4, 4] = f.height[1]
    return x, P


def _filter(f: Flight, use: np.ndarray, q: np.ndarray, keep: bool = False):
    """Kalman filter for each density in ``q`` at once: the log-likelihood (G,), and with ``keep`` the
    predicted and filtered states and covariances of every frame (for the smoother, G = 1)."""
    G = len(q)
    x, P = _start(f, G)
    loglik = np.zeros(G)
    history = []
    I5 = np.eye(5)
    for k in range(f.n):
        if k:
            F, Q = _matrices(float(f.t[k] - f.t[k - 1]), q)
            x = x @ F.T
            P = F @ P @ F.T + Q
        xp, Pp = x.copy(), P.copy()
        for z, H, R in _blocks(f, use, k):
            S = H @ P @ H.T + R
            e = z - x @ H.T
            Sinv = np.linalg.inv(S)
            K = P @ H.T @ Sinv
            x = x + np.einsum("gij,gj->gi", K, e)
            A = I5 - K @ H
            P = A @ P @ A.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
            loglik -= 0.5 * (
                np.einsum("gi,gij,gj->g", e, Sinv, e) + np.log(np.linalg.det(S)) + 2 * math.log(2 * math.pi)
            )
        if keep:
            history.append((xp[0], Pp[0], x[0], P[0]))
    return loglik, history


def _smooth(f: Flight, use: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """RTS smoother: every frame's state (n, 5) and covariance (n, 5, 5)."""
    _, hist = _filter(f, use, np.array([q]), keep=True)
    xs, Ps = np.array([h[2] for h in hist]), np.array([h[3] for h in hist])
    for k in range(f.n - 2, -1, -1):
        F, _ = _matrices(float(f.t[k + 1] - f.t[k]), np.array([q]))
        xp, Pp = hist[k + 1][0], hist[k + 1][1]
        C = np.linalg.solve(Pp, F @ hist[k][3]).T  # P_f Fᵀ P_p⁻¹ (all symmetric)
        xs[k] = hist[k][2] + C @ (xs[k + 1] - xp)
        Ps[k] = hist[k][3] + C @ (Ps[k + 1] - Pp) @ C.T
    return xs, (Ps + Ps.transpose(0, 2, 1)) / 2


def _snooped(f: Flight, use: np.ndarray, xs: np.ndarray, Ps: np.ndarray) -> np.ndarray:
    """(n, 2) normalized residual (χ², 2 dof) of each measurement in use against the smoothed states; NaN
    elsewhere."""
    d2 = np.full((f.n, 2), np.nan)
    for k in range(f.n):
        for j, (z, H, R) in zip(np.flatnonzero(use[k]), _blocks(f, use, k)):
            r = z - H @ xs[k]
            try:
                d2[k, j] = float(r @ np.linalg.solve(R - H @ Ps[k] @ H.T, r))
            except np.linalg.LinAlgError:
                d2[k, j] = 0.0
    return d2


def _worst(d2: np.ndarray, gate: float) -> list[tuple[int, int]]:
    """The measurements to drop: those above ``gate`` that are the largest of their frame and its neighbours."""
    worst = np.nan_to_num(d2, nan=0.0).max(axis=1)
    padded = np.concatenate([[0.0], worst, [0.0]])
    peak = (worst > gate) & (worst >= padded[:-2]) & (worst >= padded[2:])
    return [(int(k), int(np.nanargmax(d2[k]))) for k in np.flatnonzero(peak)]


def _fused(y, S, Q, z, R_fit) -> tuple[np.ndarray, np.ndarray]:
    """A kept frame's view centre: its smoothed prediction ``y``, ``S`` with its own centre ``z`` removed (leave
    one out), the attitude error ``Q`` added, then fused with ``z`` (covariance ``R_fit``)."""
    R = R_fit + Q
    try:
        S_loo = np.linalg.inv(np.linalg.inv(S) - np.linalg.inv(R))
    except np.linalg.LinAlgError:  # nothing but the frame itself placed it
        return z, R_fit
    y = S_loo @ (np.linalg.solve(S, y) - np.linalg.solve(R, z))
    A_inv, R_inv = np.linalg.inv(S_loo + Q), np.linalg.inv(R_fit)
    cov = np.linalg.inv(A_inv + R_inv)
    return cov @ (A_inv @ y + R_inv @ z), cov


def smooth_flight(f: Flight, cfg: SequenceConfig) -> Track:
    """The smoothed track of one flight (see the module docstring)."""
    use = np.stack([np.isfinite(f.centre[:, 0]), np.isfinite(f.gps[:, 0])], axis=1)
    gate = -2.0 * math.log(1.0 - cfg.gate)
    for _ in range(MAX_ROUNDS):
        q = float(Q_GRID[int(np.argmax(_filter(f, use, Q_GRID)[0]))])
        xs, Ps = _smooth(f, use, q)
        drop = _worst(_snooped(f, use, xs, Ps), gate)
        if not drop:
            break
        for k, j in drop:
            use[k, j] = False
    centre, cov = np.zeros((f.n, 2)), np.zeros((f.n, 2, 2))
    for k in range(f.n):
        H = np.zeros((2, 5))
        H[0, 0] = H[1, 1] = 1.0
        H[:, 4] = f.offset[k]
        y, S = H @ xs[k], H @ Ps[k] @ H.T
        Q = f.offset_var[k] * np.eye(2)
        if use[k, 0]:
            centre[k], cov[k] = _fused(y, S, Q, f.centre[k], f.centre_cov[k])
        else:
            centre[k], cov[k] = y, S + Q
    return Track(centre, cov, use[:, 0].copy(), q, float(xs[:, 4].mean()))


# ------------------------------------------------------------------------------------------------ records
def _ellipse_cov(e: dict) -> np.ndarray:
    """2×2 (east, north) covariance of a record's 95 % ellipse."""
    a = math.radians(e["azimuth_deg"])
    major, minor = np.array([math.sin(a), math.cos(a)]), np.array([math.cos(a), -math.sin(a)])
    return (e["semi_major_m"] ** 2 * np.outer(major, major) + e["semi_minor_m"] ** 2 * np.outer(minor, minor)) / (
        CHI2_2_95
    )


def _area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return abs(float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())) / 2


def _order_key(records: list[dict]) -> list[float] | None:
    """Each frame's time: seconds when every frame has a comparable capture time, else its id, else None."""
    if all(r.get("time") for r in records):
        try:
            t0 = datetime.fromisoformat(records[0]["time"])
            return [(datetime.fromisoformat(r["time"]) - t0).total_seconds() for r in records]
        except (TypeError, ValueError):  # unparseable, or local times mixed with zoned ones
            pass
    if all(r.get("id") is not None for r in records):
        return [float(r["id"]) for r in records]
    return None


def flight_observations(records: list[dict], cfg: SequenceConfig) -> tuple[Flight, list[int], Transformer]:
    """One flight's records → its :class:`Flight` (in flight order), that order (indices into ``records``) and the
    local plane's transformer (lon/lat → metres)."""
    times = _order_key(records)
    order = sorted(range(len(records)), key=lambda i: (times[i] if times else 0.0, records[i].get("key", "")))
    rs = [records[i] for i in order]
    t = np.array([times[i] for i in order]) if times else np.arange(len(rs), dtype=float)
    anchor = next((r.get("gps") or r.get("centre") for r in rs if r.get("gps") or r.get("centre")), [0.0, 0.0])
    plane = Transformer.from_crs(
        "EPSG:4326", f"+proj=aeqd +lon_0={anchor[0]} +lat_0={anchor[1]} +ellps=WGS84 +units=m", always_xy=True
    )
    n = len(rs)
    centre, gps, offset = np.full((n, 2), np.nan), np.full((n, 2), np.nan), np.zeros((n, 2))
    centre_cov, tilt = np.tile(np.eye(2), (n, 1, 1)), np.full(n, math.radians(cfg.tilt_sigma_deg))
    alts = [r["alt"] for r in rs if r.get("alt")]
    h = float(np.median(alts)) if alts else 0.0
    for k, r in enumerate(rs):
        if r.get("gps"):
            gps[k] = plane.transform(*r["gps"][:2])
        if r.get("centre") and r.get("uncertainty_ellipse"):
            centre[k] = plane.transform(*r["centre"])
            floor = cfg.min_sigma_px * _ground_pixel_m(r, plane)
            centre_cov[k] = _ellipse_cov(r["uncertainty_ellipse"]) + floor**2 * np.eye(2)
        if all(r.get(a) is not None for a in ("roll", "pitch", "yaw")):
            offset[k] = view_offset(r["roll"], r["pitch"], r["yaw"])
            tilt[k] = math.radians(cfg.attitude_sigma_deg)
    flight = Flight(t, centre, centre_cov, gps, cfg.gps_sigma_m**2, offset, (h * np.tan(tilt)) ** 2, (h, h * h or 1.0))
    return flight, order, plane


def _ground_pixel_m(r: dict, plane: Transformer) -> float:
    """A tile pixel's ground size (m) at the frame, from its footprint in lon/lat (GeoJSON; 0 for one split at the
    antimeridian) and in tile pixels."""
    fp, px = r.get("footprint"), r.get("footprint_px")
    if not fp or not px or fp.get("type") != "Polygon":
        return 0.0
    ring = fp["coordinates"][0]
    xy = np.column_stack(plane.transform(*np.asarray(ring, float)[:, :2].T))
    area_px = _area(np.asarray(px, float))
    return math.sqrt(_area(xy) / area_px) if area_px > 0 else 0.0


def smoothed_fields(records: Iterable[dict], cfg: SequenceConfig) -> dict[str, dict]:
    """Per frame key, its record's ``smoothed`` field: ``{"centre": [lon, lat], "radius_95_m", "placed_by":
    "frame" | "sequence"}``, flights by (region, flight). A flight without any position gets none."""
    flights: dict[tuple, list[dict]] = {}
    for r in records:
        flights.setdefault((r.get("region", ""), r.get("flight", "")), []).append(_observed(r))
    out = {}
    for rs in flights.values():
        flight, order, plane = flight_observations(rs, cfg)
        if not (np.isfinite(flight.gps[:, 0]).any() or np.isfinite(flight.centre[:, 0]).any()):
            continue
        track = smooth_flight(flight, cfg)
        lon, lat = plane.transform(track.centre[:, 0], track.centre[:, 1], direction="INVERSE")
        for k, i in enumerate(order):
            out[rs[i]["key"]] = {
                "centre": [float(lon[k]), float(lat[k])],
                "radius_95_m": float(track.radius_95[k]),
                "placed_by": "frame" if track.kept[k] else "sequence",
            }
    return out


_OBSERVED = (
    "key",
    "region",
    "flight",
    "id",
    "time",
    "gps",
    "alt",
    "roll",
    "pitch",
    "yaw",
    "centre",
    "uncertainty_ellipse",
    "footprint",
    "footprint_px",
)


def _observed(r: dict) -> dict:
    """The fields of a record the smoother reads (the rest is not held)."""
    return {k: r[k] for k in _OBSERVED if r.get(k) is not None}
