"""Multi-object Kalman tracker (paper section 3.2.2), batched over all tracks.

State per track: ``[px, py, vx, vy, ax, ay]`` in the world frame with the paper's
constant-acceleration prediction ``p(t+1) = p + vΔt + ½aΔt²``, ``v(t+1) = v + aΔt``
(white-jerk process noise), corrected by fused observations of position and velocity.
Static objects use the same model with ``v = a = 0`` held exactly.

Association is global nearest neighbour: a position Mahalanobis gate, type compatibility,
then the Hungarian algorithm (``scipy.optimize.linear_sum_assignment``) on the position +
velocity Mahalanobis distance. Tracks are born tentative, confirmed after
``confirm_hits`` hits in ``confirm_window`` ticks, and deleted when unseen too long
(1 s for moving objects, 60 s for furniture, which the 87° detector only sees while
facing it) or when their position σ grows too large.

Latency: zero ticks. The ``tracks`` output at tick k already includes the observations of
tick k; a new object shows up at its second hit (one tick after it is first seen).

Every formula is one numpy operation over all tracks / all track-observation pairs; the
``KalmanTracker`` system only converts frames, calls ``tracker_step`` and stores its result.
On the hot path those element-wise operations run as compiled loops (numba), held bit for bit
to the numpy references kept here (``tracker_step_reference``, ``confirmed_tracks_reference``,
...); the small matrix products stay numpy (BLAS), whose rounding the trajectories carry.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import weakref
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State, ValueProducer
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from orr_drake.geometry import frame_rotation
from orr_drake.objects import STATIC, Observations, SharedOnCopy, Tracks
from orr_drake.seeding import tick_of
from orr_drake.timing import timed

#: χ²(2 dof) quantile at 1 - 1e-6: a true pair is gated out once in a million. A 99.9 %
#: gate rejects one correct pair per thousand, i.e. more than one duplicate track per
#: second among 60 objects at 20 Hz; the Hungarian step, not the gate, resolves
#: competition between nearby objects.
GATE_CHI2_2DOF = 27.631

_BIG = 1e9  # cost of a gated-out pair in the assignment
_DENSE_PAIRS = 10_000  # above this many track-observation pairs, prefilter with a k-d tree


@dataclass(frozen=True)
class TrackerParams:
    """Tuning of the tracker (SI units).

    Moving objects: white-jerk process noise of spectral density ``q_dynamic`` (m²/s⁵).
    Static objects: the same model with velocity and acceleration held at exactly zero
    (they are furniture), plus a position random walk ``q_static`` (m²/s) so that the
    estimate keeps averaging and follows slow pose-estimate drift instead of freezing;
    with a zero-velocity model a remembered chair does not wander off while unseen.
    """

    q_dynamic: float = 1.0
    q_static: float = 1e-4
    velocity_sigma: float = 0.1  # σ of a detected velocity component (m/s), as the detector's
    # σ of the velocity a new moving track starts with (m/s); None: ``velocity_sigma``. Where
    # velocity is not measured (``velocity_sigma`` huge, the scan tracker) a new track must
    # not start with that σ: one tick later its position gate would span the whole room.
    birth_velocity_sigma: float | None = None
    min_position_sigma: float = 0.005  # floor on an observation's σ: no measurement is perfect
    init_accel_sigma_dynamic: float = 1.0  # σ of the unobserved acceleration at birth (m/s²)
    # Mahalanobis² gate on position only. Velocity enters the assignment cost but not the
    # gate: simulated agents switch goals with a step in velocity (0.3 -> 1.1 m/s within a
    # tick), which a velocity gate would turn into a lost track and a duplicate.
    gate: float = GATE_CHI2_2DOF
    confirm_hits: int = 2
    confirm_window: int = 3  # ticks; at most 30 (bit mask)
    max_unseen_dynamic_s: float = 1.0
    max_unseen_static_s: float = 60.0
    max_position_sigma: float = 2.0  # m; a track this vague is no longer useful
    confidence_gain: float = 0.5  # EMA gain of the track confidence toward each hit's confidence
    # Time constant (s) of the acceleration's fade while a track goes unseen (0: none).
    # On ORCA crowds seen by a turning robot: coasting RMSE 0.22 -> 0.19 m.
    coast_accel_decay_s: float = 0.3


@dataclass(frozen=True, eq=False)
class TrackState(SharedOnCopy):
    """All tracks (tentative and confirmed) after the update of tick ``tick``; rows sorted
    by id. Held in the tracker's abstract state; never mutated once built."""

    tick: int  # tick of the last update, -1 before the first
    next_id: int
    ids: np.ndarray  # (T,) int
    types: np.ndarray  # (T,) int
    kinds: np.ndarray  # (T,) int
    x: np.ndarray  # (T, 6) [px, py, vx, vy, ax, ay]
    P: np.ndarray  # (T, 3, 3) per-axis covariance of [p, v, a] (the 6×6 is P ⊗ I₂)
    sizes: np.ndarray  # (T, 2)
    confidences: np.ndarray  # (T,) EMA of the hits' detection confidences
    truth_ids: np.ndarray  # (T,) truth id of the last associated observation (evaluation only)
    hits: np.ndarray  # (T,) int bit mask: bit k set = hit k ticks ago
    age: np.ndarray  # (T,) int ticks since birth, 1 at birth
    last_seen: np.ndarray  # (T,) int tick of the last hit
    confirmed: np.ndarray  # (T,) bool

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> TrackState:
        """No tracks, before the first tick."""
        zi = np.zeros(0, dtype=np.int64)
        return TrackState(-1, 0, zi, zi, zi, np.zeros((0, 6)), np.zeros((0, 3, 3)), np.zeros((0, 2)),
                          np.zeros(0), zi, zi, zi, zi, np.zeros(0, dtype=bool))


@dataclass
class StepStats:
    """What one ``tracker_step`` did (for tests and diagnostics)."""

    matched: int = 0
    born: int = 0
    deleted: int = 0
    pairs: list[tuple[int, int]] = field(default_factory=list)  # (track id, observation row)


# ----------------------------------------------------------------------------- model
#
# F = F₁ ⊗ I₂ and Q = Q₁ ⊗ I₂ act on each axis alike, and every measurement has the same
# σ on both axes (fused σ is isotropic and a rotation keeps it so), as has the covariance
# at birth. The 6×6 covariance therefore stays exactly P₁ ⊗ I₂: the tracker carries the
# 3×3 per-axis P₁ of [p, v, a] and updates both axes with one gain. That is exact, not an
# approximation, and turns every 6×6 / 4×4 product and solve into closed-form 3×3 / 2×2
# arithmetic over all tracks at once.


def ca_transition(dt: float) -> np.ndarray:
    """Per-axis 3×3 constant-acceleration transition of ``[p, v, a]`` (section 3.2.2:
    ``p + vΔt + ½aΔt²``, ``v + aΔt``, ``a``); the 6×6 one is ``kron(F₁, I₂)``."""
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def ca_process_noise(dt: float) -> np.ndarray:
    """Per-axis 3×3 white-jerk process noise for unit spectral density (times ``q``)."""
    return np.array([
        [dt**5 / 20, dt**4 / 8, dt**3 / 6],
        [dt**4 / 8, dt**3 / 3, dt**2 / 2],
        [dt**3 / 6, dt**2 / 2, dt],
    ])


def full_covariance(P: np.ndarray) -> np.ndarray:
    """``(T, 6, 6)`` covariances of ``[px, py, vx, vy, ax, ay]`` from per-axis ``(T, 3, 3)``."""
    out = np.zeros((len(P), 6, 6))
    out[:, 0::2, 0::2] = P  # x-axis entries (indices 0, 2, 4)
    out[:, 1::2, 1::2] = P  # y-axis entries (indices 1, 3, 5)
    return out


def predict(
    x: np.ndarray, P: np.ndarray, q: np.ndarray, dt: float, q_position: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Predict all tracks ``dt`` ahead (section 3.2.2): ``x ← F x``,
    ``P ← F P Fᵀ + q Q_jerk + q_position Δt e₀e₀ᵀ``.

    Args:
        x: ``(T, 6)`` states ``[px, py, vx, vy, ax, ay]``; P: ``(T, 3, 3)`` per-axis
            covariances; q: ``(T,)`` jerk spectral densities (m²/s⁵); q_position:
            ``(T,)`` position random-walk densities (m²/s), none if omitted.
    """
    f = ca_transition(dt)
    x_new = (f @ x.reshape(-1, 3, 2)).reshape(-1, 6)
    P_new = f @ P @ f.T + q[:, None, None] * ca_process_noise(dt)
    if q_position is not None:
        P_new[:, 0, 0] += q_position * dt
    return x_new, P_new


@functools.lru_cache(maxsize=32)
def _ca_cached(dt: float) -> tuple[np.ndarray, np.ndarray]:
    f, q = ca_transition(dt), ca_process_noise(dt)
    f.setflags(write=False)
    q.setflags(write=False)
    return f, q


def _ca_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``ca_transition(dt)``, ``ca_process_noise(dt)`` (read-only, cached per ``dt``; a zero
    is not cached, since ``-0.0 == 0.0`` would share an entry)."""
    if type(dt) is float and dt != 0.0:
        return _ca_cached(dt)
    return ca_transition(dt), ca_process_noise(dt)


@njit(cache=True, error_model="numpy")
def _add_process_noise_nb(P, static, q_dynamic, q_static, qj, dt):  # pragma: no cover - compiled
    """``predict``'s ``P += q Q_jerk``, then ``P[:, 0, 0] += q_position dt`` in place, with
    ``q = where(static, 0, q_dynamic)`` and ``q_position = where(static, q_static, 0)``."""
    for t in range(P.shape[0]):
        q = 0.0 if static[t] else q_dynamic
        for i in range(3):
            for j in range(3):
                P[t, i, j] = P[t, i, j] + q * qj[i, j]
        P[t, 0, 0] += (q_static if static[t] else 0.0) * dt


def _innovation(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Innovation ``y`` (K, 2, 2: [p, v] × axes) and the entries ``(a, b, c)`` of the
    per-axis ``S⁻¹ = [[a, b], [b, c]]``, ``S = P_HH + diag(r)`` inverted in closed form."""
    s00 = P[:, 0, 0] + r[:, 0]
    s01 = P[:, 0, 1]
    s11 = P[:, 1, 1] + r[:, 1]
    inv_det = 1.0 / (s00 * s11 - s01 * s01)
    y = z.reshape(-1, 2, 2) - x.reshape(-1, 3, 2)[:, :2, :]
    return y, s11 * inv_det, -s01 * inv_det, s00 * inv_det


def kalman_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Batched Kalman correction by position + velocity measurements (``H = [I₄ 0]``).

    Args:
        x: ``(K, 6)`` states; P: ``(K, 3, 3)`` per-axis covariances; z: ``(K, 4)``
            measurements ``[px, py, vx, vy]``; r: ``(K, 2)`` variances of a position and of
            a velocity component.
    Returns:
        Corrected ``x`` and ``P = P - G H P`` with ``G = P Hᵀ S⁻¹`` (symmetrised).
    """
    if len(x) == 0:
        return x.copy(), P.copy()
    y, a, b, c = _innovation(x, P, z, r)
    ph = P[:, :, :2]  # P Hᵀ, (K, 3, 2)
    gain = np.empty_like(ph)
    gain[:, :, 0] = ph[:, :, 0] * a[:, None] + ph[:, :, 1] * b[:, None]
    gain[:, :, 1] = ph[:, :, 0] * b[:, None] + ph[:, :, 1] * c[:, None]
    x_new = (x.reshape(-1, 3, 2) + gain @ y).reshape(-1, 6)
    P_new = P - gain @ P[:, :2, :]
    return x_new, 0.5 * (P_new + P_new.transpose(0, 2, 1))


def mahalanobis2(x: np.ndarray, P: np.ndarray, z: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``(K,)`` Mahalanobis² of position + velocity measurements ``z`` (K, 4) against
    paired tracks: the sum over both axes of ``yᵀ S⁻¹ y`` (4 degrees of freedom)."""
    y, a, b, c = _innovation(x, P, z, r)
    yp, yv = y[:, 0, :], y[:, 1, :]
    return (a * (yp * yp).sum(axis=1) + 2.0 * b * (yp * yv).sum(axis=1)
            + c * (yv * yv).sum(axis=1))


def position_gate(
    x: np.ndarray, P: np.ndarray, zp: np.ndarray, var: np.ndarray, threshold: float
) -> np.ndarray:
    """``(T, M)`` mask of track-observation pairs whose position Mahalanobis²
    ``|Δp|² / (P_pp + σ²)`` is within ``threshold``, over all pairs at once."""
    dx = zp[None, :, 0] - x[:, None, 0]
    dy = zp[None, :, 1] - x[:, None, 1]
    return dx * dx + dy * dy <= threshold * (P[:, None, 0, 0] + var[None, :])


def _candidate_pairs_kdtree(
    x: np.ndarray,
    P: np.ndarray,
    track_types: np.ndarray,
    z: np.ndarray,
    r: np.ndarray,
    obs_types: np.ndarray,
    threshold: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The pairs of ``position_gate`` & equal types, found through a k-d tree of the
    observations instead of all T × M pairs (hundreds of objects). Each track's search
    radius bounds its gate for the least certain observation; the exact gate follows."""
    tree = cKDTree(z[:, :2])
    radii = np.sqrt(threshold * (P[:, 0, 0] + r[:, 0].max()))
    found = tree.query_ball_point(x[:, :2], radii, return_sorted=True)
    lens = np.fromiter(map(len, found), dtype=np.int64, count=len(found))
    ti = np.repeat(np.arange(len(x)), lens)
    oj = np.fromiter(itertools.chain.from_iterable(found), dtype=np.int64, count=int(lens.sum()))
    d = z[oj, :2] - x[ti, :2]
    ok = (track_types[ti] == obs_types[oj]) & (
        np.einsum("ki,ki->k", d, d) <= threshold * (P[ti, 0, 0] + r[oj, 0])
    )
    return ti[ok], oj[ok]


def _is(a: object, dtype: type, ndim: int) -> bool:
    """``a`` is an ndarray of ``dtype`` with ``ndim`` dimensions (what the kernels take)."""
    return type(a) is np.ndarray and a.dtype == dtype and a.ndim == ndim


@njit(cache=True, error_model="numpy")
def _dense_pairs_nb(x, P, track_types, z, r, obs_types, threshold):  # pragma: no cover - compiled
    """``associate``'s dense candidates: ``np.nonzero`` of equal types & ``position_gate``
    (track-major order), and which pairs are the only candidate of both their rows."""
    T, M = x.shape[0], z.shape[0]
    cand = np.zeros((T, M), dtype=np.bool_)
    per_track = np.zeros(T, dtype=np.int64)
    per_obs = np.zeros(M, dtype=np.int64)
    n = 0
    for t in range(T):
        for o in range(M):
            if track_types[t] != obs_types[o]:
                continue
            dx = z[o, 0] - x[t, 0]
            dy = z[o, 1] - x[t, 1]
            if dx * dx + dy * dy <= threshold * (P[t, 0, 0] + r[o, 0]):
                cand[t, o] = True
                per_track[t] += 1
                per_obs[o] += 1
                n += 1
    ti = np.empty(n, dtype=np.int64)
    oj = np.empty(n, dtype=np.int64)
    lone = np.empty(n, dtype=np.bool_)
    k = 0
    for t in range(T):
        for o in range(M):
            if cand[t, o]:
                ti[k] = t
                oj[k] = o
                lone[k] = per_track[t] == 1 and per_obs[o] == 1
                k += 1
    return ti, oj, lone


def associate(
    x: np.ndarray,
    P: np.ndarray,
    track_types: np.ndarray,
    z: np.ndarray,
    r: np.ndarray,
    obs_types: np.ndarray,
    params: TrackerParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Global nearest-neighbour association: gate, type compatibility, Hungarian.

    A pair is admissible when types are equal (a static detection never updates a moving
    track and vice versa) and the position Mahalanobis² is within ``params.gate``. Pairs
    that are the only candidate of both their track and their observation are matched
    directly; the rest go to ``linear_sum_assignment`` on the position + velocity
    Mahalanobis² (so two pedestrians crossing are told apart by their headings), which
    maximises the number of matches, then minimises the summed cost. Returns the matched
    (track rows, observation rows), sorted by track row.
    """
    T, M = len(x), len(z)
    e = np.zeros(0, dtype=np.int64)
    if T == 0 or M == 0:
        return e, e
    lone = None
    if T * M <= _DENSE_PAIRS and _is(x, np.float64, 2) and _is(P, np.float64, 3) and _is(z, np.float64, 2) \
            and _is(r, np.float64, 2) and _is(track_types, np.int64, 1) and _is(obs_types, np.int64, 1) \
            and x.shape[1] >= 2 and P.shape[1:] == (3, 3) and len(P) == T and z.shape[1] >= 2 \
            and r.shape[0] == M and r.shape[1] >= 1 and len(track_types) == T and len(obs_types) == M:
        ti, oj, lone = _dense_pairs_nb(x, P, track_types, z, r, obs_types, float(params.gate))
    elif T * M <= _DENSE_PAIRS:
        cand = (track_types[:, None] == obs_types[None, :]) & position_gate(
            x, P, z[:, :2], r[:, 0], params.gate
        )
        ti, oj = np.nonzero(cand)
    else:
        ti, oj = _candidate_pairs_kdtree(x, P, track_types, z, r, obs_types, params.gate)
    if len(ti) == 0:
        return e, e
    if lone is None:
        lone = (np.bincount(ti, minlength=T)[ti] == 1) & (np.bincount(oj, minlength=M)[oj] == 1)
    if lone.all():
        return ti, oj  # np.nonzero order: already sorted by track row
    rest = ~lone
    d2 = mahalanobis2(x[ti[rest]], P[ti[rest]], z[oj[rest]], r[oj[rest]])
    ut, tr_i = np.unique(ti[rest], return_inverse=True)
    uo, oc_i = np.unique(oj[rest], return_inverse=True)
    cost = np.full((len(ut), len(uo)), _BIG)
    cost[tr_i, oc_i] = d2
    rr, cc = linear_sum_assignment(cost)
    good = cost[rr, cc] < _BIG
    rows = np.concatenate([ti[lone], ut[rr[good]]])
    cols = np.concatenate([oj[lone], uo[cc[good]]])
    order = np.argsort(rows, kind="stable")
    return rows[order], cols[order]


# ----------------------------------------------------------------------------- frames


def _finite_rows(obs: Observations) -> np.ndarray:
    """Rows of ``obs`` whose numbers are all finite, with a non-negative σ."""
    pos, vel, siz, sig, conf = obs.positions, obs.velocities, obs.sizes, obs.position_sigmas, obs.confidences
    if _is(pos, np.float64, 2) and _is(vel, np.float64, 2) and _is(siz, np.float64, 2) \
            and _is(sig, np.float64, 1) and _is(conf, np.float64, 1) \
            and pos.shape == vel.shape == siz.shape == (len(sig), 2) and conf.shape == sig.shape:
        return _finite_rows_nb(pos, vel, siz, sig, conf)
    return _finite_rows_reference(obs)


def _finite_rows_reference(obs: Observations) -> np.ndarray:
    """Plain reference of ``_finite_rows_nb`` (and the path for other dtypes and shapes)."""
    # A sum is finite only if every term is (inf - inf is NaN): one test per row.
    total = (obs.positions.sum(axis=1) + obs.velocities.sum(axis=1) + obs.sizes.sum(axis=1)
             + obs.position_sigmas + obs.confidences)
    return np.isfinite(total) & (obs.position_sigmas >= 0)


@njit(cache=True, error_model="numpy")
def _finite_rows_nb(pos, vel, siz, sig, conf):  # pragma: no cover - compiled
    """``_finite_rows_reference`` row by row, summing in numpy's order (so that a sum of
    finite numbers overflows exactly where numpy's does)."""
    n = sig.size
    ok = np.empty(n, dtype=np.bool_)
    for i in range(n):
        total = (pos[i, 0] + pos[i, 1]) + (vel[i, 0] + vel[i, 1]) + (siz[i, 0] + siz[i, 1]) + sig[i] + conf[i]
        ok[i] = np.isfinite(total) & (sig[i] >= 0)
    return ok


def _rows(obs: Observations, ok: np.ndarray) -> Observations:
    return Observations(
        types=obs.types[ok], kinds=obs.kinds[ok], positions=obs.positions[ok],
        velocities=obs.velocities[ok], sizes=obs.sizes[ok], confidences=obs.confidences[ok],
        position_sigmas=obs.position_sigmas[ok], lidar_refined=obs.lidar_refined[ok],
        truth_ids=obs.truth_ids[ok],
    )


def observations_to_world(obs: Observations, pose: np.ndarray) -> Observations:
    """Observations moved from the robot frame to the world frame of ``pose = [x, y, θ]``:
    ``p_w = p_r0 + R(θ) p``, ``v_w = R(θ) v`` (velocities are ground-relative already).

    Rows with non-finite numbers are dropped; a non-finite pose drops everything (the
    tracker then only predicts). Isotropic σ is unchanged by the rotation.
    """
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if len(obs) == 0 or pose.size != 3 or not _all_finite3(pose):
        return Observations.empty()
    ok = _finite_rows(obs)
    if not ok.all():
        obs = _rows(obs, ok)
    rot_t = frame_rotation(pose[2])  # R(θ)ᵀ, for row vectors
    positions, velocities = pose[:2] + obs.positions @ rot_t, obs.velocities @ rot_t
    if type(obs) is not Observations:
        return dataclasses.replace(obs, positions=positions, velocities=velocities)
    return Observations(types=obs.types, kinds=obs.kinds, positions=positions, velocities=velocities,
                        sizes=obs.sizes, confidences=obs.confidences, position_sigmas=obs.position_sigmas,
                        lidar_refined=obs.lidar_refined, truth_ids=obs.truth_ids)


def _all_finite3(v: np.ndarray) -> bool:
    a, b, c = v.tolist()
    return math.isfinite(a) and math.isfinite(b) and math.isfinite(c)


# ----------------------------------------------------------------------------- one step


def tracker_step(
    state: TrackState,
    obs: Observations,
    tick: int,
    dt: float,
    params: TrackerParams | None = None,
    stats: StepStats | None = None,
) -> TrackState:
    """One full tracker update at ``tick``: predict, associate, correct, birth, confirm,
    delete. ``obs`` is in the world frame (``observations_to_world``).

    Prediction spans the ticks since ``state.tick`` (normally one, ``dt``). A new object
    appears as a confirmed track at its ``confirm_hits``-th hit; an existing confirmed
    track reflects the observation of ``tick`` in the result of this same step.
    """
    params = params if params is not None else TrackerParams()
    if state.tick >= 0 and tick <= state.tick:
        return state
    ok = _finite_rows(obs)
    if not ok.all():
        obs = _rows(obs, ok)  # a sensor fault must not poison the filter
    if not (_fast_state(state) and _fast_obs(obs)):
        return tracker_step_reference(state, obs, tick, dt, params, stats)
    # tracker_step_reference's numbers in compiled loops; its matrix products (BLAS) stay.
    steps = tick - state.tick if state.tick >= 0 else 1
    dt_eff = steps * dt
    window_mask = (1 << params.confirm_window) - 1

    # Predict (section 3.2.2), every track at once (``predict``).
    static = state.types == STATIC
    f, qj = _ca_matrices(dt_eff)
    x = (f @ state.x.reshape(-1, 3, 2)).reshape(-1, 6)
    P = f @ state.P @ f.T
    _add_process_noise_nb(P, static, float(params.q_dynamic), float(params.q_static), qj, float(dt_eff))

    # Measurements: position and velocity, diagonal R.
    z, r, var_p = _measurements_nb(obs.positions, obs.velocities, obs.position_sigmas,
                                   float(params.min_position_sigma), float(params.velocity_sigma**2))

    rows, cols = associate(x, P, state.types, z, r, obs.types, params)
    if len(rows):  # kalman_update of the matched rows, in place
        xg, Pg, y, gain = _gain_nb(x, P, z, r, rows, cols)
        _apply_gain_nb(x, P, rows, xg, Pg, gain @ y, gain @ Pg[:, :2, :])

    # The coasting decay applies where some track is unhit (rows are distinct).
    decay = params.coast_accel_decay_s > 0 and len(rows) < len(state)
    hits, age, last_seen, conf, kinds, sizes, truth, confirmed, keep = _bookkeeping_nb(
        x, P, rows, cols, static, state.hits, state.age, state.last_seen, state.confirmed,
        state.confidences, state.kinds, state.sizes, state.truth_ids,
        obs.confidences, obs.kinds, obs.sizes, obs.truth_ids,
        decay, float(np.exp(-dt_eff / params.coast_accel_decay_s)) if decay else 1.0,
        min(steps, params.confirm_window), window_mask, steps, tick, float(dt),
        float(params.confidence_gain), params.confirm_hits, params.confirm_window,
        float(params.max_unseen_static_s), float(params.max_unseen_dynamic_s),
        float(params.max_position_sigma**2),
    )
    new = _births_and_state(state, obs, tick, params, stats, rows, cols, z, var_p, keep, {
        "ids": state.ids, "types": state.types, "kinds": kinds, "x": x, "P": P, "sizes": sizes,
        "confidences": conf, "truth_ids": truth, "hits": hits, "age": age, "last_seen": last_seen,
        "confirmed": confirmed,
    })
    _FAST_STATES.add(new)
    return new


#: States made by the compiled path of ``tracker_step`` (dtypes and shapes known good), so
#: that ``_fast_state`` need not look again; weak, so it holds no state alive.
_FAST_STATES: weakref.WeakSet[TrackState] = weakref.WeakSet()
_F8, _I8, _B1 = np.dtype(np.float64), np.dtype(np.int64), np.dtype(np.bool_)


def _fast_state(state: TrackState) -> bool:
    """``state`` holds the dtypes and shapes ``tracker_step`` makes (what the kernels take)."""
    if state in _FAST_STATES:
        return True
    n = len(state.ids)
    vec = (n,)
    for v, dtype, shape in ((state.x, _F8, (n, 6)), (state.P, _F8, (n, 3, 3)), (state.sizes, _F8, (n, 2)),
                            (state.confidences, _F8, vec), (state.confirmed, _B1, vec), (state.ids, _I8, vec),
                            (state.types, _I8, vec), (state.kinds, _I8, vec), (state.truth_ids, _I8, vec),
                            (state.hits, _I8, vec), (state.age, _I8, vec), (state.last_seen, _I8, vec)):
        if type(v) is not np.ndarray or v.dtype != dtype or v.shape != shape:
            return False
    return True


def _fast_obs(obs: Observations) -> bool:
    """``obs`` holds the dtypes and shapes fusion makes (what the kernels take)."""
    n = len(obs.types)
    vec, pair = (n,), (n, 2)
    for v, dtype, shape in ((obs.positions, _F8, pair), (obs.velocities, _F8, pair), (obs.sizes, _F8, pair),
                            (obs.confidences, _F8, vec), (obs.position_sigmas, _F8, vec),
                            (obs.types, _I8, vec), (obs.kinds, _I8, vec), (obs.truth_ids, _I8, vec)):
        if type(v) is not np.ndarray or v.dtype != dtype or v.shape != shape:
            return False
    return True


@njit(cache=True, error_model="numpy")
def _measurements_nb(pos, vel, sig, min_sigma, vel_var):  # pragma: no cover - compiled
    """``z = [p, v]`` (M, 4), ``r = [max(σ, min σ)², vel_var]`` (M, 2) and the position variances."""
    n = sig.size
    z = np.empty((n, 4))
    r = np.empty((n, 2))
    var_p = np.empty(n)
    for i in range(n):
        s = sig[i] if sig[i] >= min_sigma else min_sigma  # np.maximum (NaN from min_sigma kept)
        var_p[i] = s * s
        z[i, 0] = pos[i, 0]
        z[i, 1] = pos[i, 1]
        z[i, 2] = vel[i, 0]
        z[i, 3] = vel[i, 1]
        r[i, 0] = var_p[i]
        r[i, 1] = vel_var
    return z, r, var_p


@njit(cache=True, error_model="numpy")
def _gain_nb(x, P, z, r, rows, cols):  # pragma: no cover - compiled
    """``kalman_update`` of ``x[rows], P[rows]`` by ``z[cols], r[cols]`` up to its two
    matrix products: the gathered rows, the innovation ``y`` and the gain."""
    K = rows.size
    xg = np.empty((K, 6))
    Pg = np.empty((K, 3, 3))
    y = np.empty((K, 2, 2))
    gain = np.empty((K, 3, 2))
    for k in range(K):
        t, o = rows[k], cols[k]
        for i in range(6):
            xg[k, i] = x[t, i]
        for i in range(3):
            for j in range(3):
                Pg[k, i, j] = P[t, i, j]
        s00 = Pg[k, 0, 0] + r[o, 0]
        s01 = Pg[k, 0, 1]
        s11 = Pg[k, 1, 1] + r[o, 1]
        inv_det = 1.0 / (s00 * s11 - s01 * s01)
        a, b, c = s11 * inv_det, -s01 * inv_det, s00 * inv_det
        for i in range(2):
            for j in range(2):
                y[k, i, j] = z[o, 2 * i + j] - xg[k, 2 * i + j]
        for i in range(3):
            gain[k, i, 0] = Pg[k, i, 0] * a + Pg[k, i, 1] * b
            gain[k, i, 1] = Pg[k, i, 0] * b + Pg[k, i, 1] * c
    return xg, Pg, y, gain


@njit(cache=True, error_model="numpy")
def _apply_gain_nb(x, P, rows, xg, Pg, gy, gP):  # pragma: no cover - compiled
    """The rest of ``kalman_update`` (``gy = gain @ y``, ``gP = gain @ Pg[:, :2, :]``),
    written back to ``x[rows], P[rows]``."""
    pn = np.empty((3, 3))
    for k in range(rows.size):
        t = rows[k]
        for i in range(3):
            for j in range(2):
                x[t, 2 * i + j] = xg[k, 2 * i + j] + gy[k, i, j]
        for i in range(3):
            for j in range(3):
                pn[i, j] = Pg[k, i, j] - gP[k, i, j]
        for i in range(3):
            for j in range(3):
                P[t, i, j] = 0.5 * (pn[i, j] + pn[j, i])


@njit(cache=True, error_model="numpy")
def _bookkeeping_nb(x, P, rows, cols, static, hits0, age0, last_seen0, confirmed0, conf0, kinds0, sizes0,
                    truth0, obs_conf, obs_kinds, obs_sizes, obs_truth, decay, factor, shift, window_mask,
                    steps, tick, dt, gain, confirm_hits, window, max_static, max_dynamic,
                    max_p2):  # pragma: no cover - compiled
    """``tracker_step_reference`` from the coasting decay (on ``x`` in place) to ``keep``."""
    T = hits0.size
    hit = np.zeros(T, dtype=np.bool_)
    for k in range(rows.size):
        hit[rows[k]] = True
    if decay:
        for t in range(T):
            if not hit[t]:
                x[t, 4] *= factor
                x[t, 5] *= factor
    conf = conf0.copy()
    kinds = kinds0.copy()
    sizes = sizes0.copy()
    truth = truth0.copy()
    for k in range(rows.size):
        t, o = rows[k], cols[k]
        conf[t] += gain * (obs_conf[o] - conf[t])
        kinds[t] = obs_kinds[o]
        sizes[t, 0] = obs_sizes[o, 0]
        sizes[t, 1] = obs_sizes[o, 1]
        truth[t] = obs_truth[o]
    hits = np.empty(T, dtype=np.int64)
    age = np.empty(T, dtype=np.int64)
    last_seen = np.empty(T, dtype=np.int64)
    confirmed = np.empty(T, dtype=np.bool_)
    keep = np.empty(T, dtype=np.bool_)
    for t in range(T):
        h = ((hits0[t] << shift) | np.int64(hit[t])) & window_mask
        hits[t] = h
        age[t] = age0[t] + steps
        last_seen[t] = tick if hit[t] else last_seen0[t]
        bits = 0
        while h:  # np.bitwise_count (h >= 0)
            bits += h & 1
            h >>= 1
        confirmed[t] = confirmed0[t] | (bits >= confirm_hits)
        unseen_s = (tick - last_seen[t]) * dt
        max_unseen = max_static if static[t] else max_dynamic
        # numpy's sums: x.sum(axis=1) left to right, P.sum(axis=(1, 2)) pairwise over 8 then the 9th.
        xs = ((((x[t, 0] + x[t, 1]) + x[t, 2]) + x[t, 3]) + x[t, 4]) + x[t, 5]
        ps = (((P[t, 0, 0] + P[t, 0, 1]) + (P[t, 0, 2] + P[t, 1, 0]))
              + ((P[t, 1, 1] + P[t, 1, 2]) + (P[t, 2, 0] + P[t, 2, 1]))) + P[t, 2, 2]
        keep[t] = ((confirmed[t] | (age[t] < window)) & (unseen_s <= max_unseen) & (P[t, 0, 0] <= max_p2)
                   & np.isfinite(xs + ps))
    return hits, age, last_seen, conf, kinds, sizes, truth, confirmed, keep


def tracker_step_reference(
    state: TrackState,
    obs: Observations,
    tick: int,
    dt: float,
    params: TrackerParams | None = None,
    stats: StepStats | None = None,
) -> TrackState:
    """Plain numpy reference of ``tracker_step`` (same arguments and results); it also
    serves states and observations whose arrays are not of the dtypes the tracker makes."""
    params = params if params is not None else TrackerParams()
    if state.tick >= 0 and tick <= state.tick:
        return state
    ok = _finite_rows_reference(obs)
    if not ok.all():
        obs = _rows(obs, ok)  # a sensor fault must not poison the filter
    steps = tick - state.tick if state.tick >= 0 else 1
    dt_eff = steps * dt
    window_mask = (1 << params.confirm_window) - 1

    # Predict (section 3.2.2), every track at once.
    static = state.types == STATIC
    x, P = predict(state.x, state.P, np.where(static, 0.0, params.q_dynamic), dt_eff,
                   np.where(static, params.q_static, 0.0))

    # Measurements: position and velocity, diagonal R.
    n_obs = len(obs)
    var_p = np.maximum(obs.position_sigmas, params.min_position_sigma) ** 2
    z = np.empty((n_obs, 4))
    z[:, :2] = obs.positions
    z[:, 2:] = obs.velocities
    r = np.empty((n_obs, 2))
    r[:, 0] = var_p
    r[:, 1] = params.velocity_sigma**2

    rows, cols = associate(x, P, state.types, z, r, obs.types, params)
    if len(rows):
        x[rows], P[rows] = kalman_update(x[rows], P[rows], z[cols], r[cols])

    hit = np.zeros(len(state), dtype=bool)
    hit[rows] = True
    if params.coast_accel_decay_s > 0 and not hit.all():
        # Unseen, an acceleration estimate is extrapolated quadratically by the CA model;
        # let it fade so a coasting track tends to constant velocity.
        x[~hit, 4:6] *= np.exp(-dt_eff / params.coast_accel_decay_s)
    hits = ((state.hits << min(steps, params.confirm_window)) | hit) & window_mask
    age = state.age + steps
    last_seen = np.where(hit, tick, state.last_seen)
    conf = state.confidences.copy()
    conf[rows] += params.confidence_gain * (obs.confidences[cols] - conf[rows])
    kinds = state.kinds.copy()
    kinds[rows] = obs.kinds[cols]
    sizes = state.sizes.copy()
    sizes[rows] = obs.sizes[cols]
    truth = state.truth_ids.copy()
    truth[rows] = obs.truth_ids[cols]
    confirmed = state.confirmed | (np.bitwise_count(hits) >= params.confirm_hits)

    # Deletion: tentative tracks that failed to confirm within their window; tracks unseen
    # too long for their type; tracks whose position σ has grown useless; numerical faults.
    unseen_s = (tick - last_seen) * dt
    max_unseen = np.where(static, params.max_unseen_static_s, params.max_unseen_dynamic_s)
    keep = (confirmed | (age < params.confirm_window)) & (unseen_s <= max_unseen)
    keep &= P[:, 0, 0] <= params.max_position_sigma**2
    keep &= np.isfinite(x.sum(axis=1) + P.sum(axis=(1, 2)))

    return _births_and_state(state, obs, tick, params, stats, rows, cols, z, var_p, keep, {
        "ids": state.ids, "types": state.types, "kinds": kinds, "x": x, "P": P, "sizes": sizes,
        "confidences": conf, "truth_ids": truth, "hits": hits, "age": age, "last_seen": last_seen,
        "confirmed": confirmed,
    })


def _births_and_state(
    state: TrackState, obs: Observations, tick: int, params: TrackerParams, stats: StepStats | None,
    rows: np.ndarray, cols: np.ndarray, z: np.ndarray, var_p: np.ndarray, keep: np.ndarray,
    rows_kept: dict[str, np.ndarray],
) -> TrackState:
    """The end of ``tracker_step``: births from the unmatched observations, ``stats``, and
    the new state from the kept rows then the born ones."""
    n_obs = len(obs)
    # Birth: every unmatched observation starts a tentative track, ids in row order.
    nb = n_obs - len(cols)
    if nb:
        free = np.ones(n_obs, dtype=bool)
        free[cols] = False
        fb = np.flatnonzero(free)
        moving = (obs.types[fb] != STATIC).astype(float)
        xb = np.zeros((nb, 6))
        xb[:, :2] = z[fb, :2]
        # Static: v = a = 0 with zero variance, so no velocity gain ever moves them.
        xb[:, 2:4] = z[fb, 2:4] * moving[:, None]
        Pb = np.zeros((nb, 3, 3))
        Pb[:, 0, 0] = var_p[fb]
        birth_sigma = params.birth_velocity_sigma
        birth_sigma = params.velocity_sigma if birth_sigma is None else birth_sigma
        Pb[:, 1, 1] = moving * birth_sigma**2
        Pb[:, 2, 2] = moving * params.init_accel_sigma_dynamic**2

    if stats is not None:
        stats.matched = len(rows)
        stats.born = nb
        stats.deleted = int((~keep).sum())
        stats.pairs = [(int(state.ids[r]), int(c)) for r, c in zip(rows, cols, strict=True)]

    if not keep.all():
        rows_kept = {name: v[keep] for name, v in rows_kept.items()}
    if nb:
        born = {
            "ids": state.next_id + np.arange(nb, dtype=np.int64),
            "types": obs.types[fb].astype(np.int64), "kinds": obs.kinds[fb].astype(np.int64),
            "x": xb, "P": Pb, "sizes": obs.sizes[fb], "confidences": obs.confidences[fb],
            "truth_ids": obs.truth_ids[fb].astype(np.int64), "hits": np.ones(nb, dtype=np.int64),
            "age": np.ones(nb, dtype=np.int64), "last_seen": np.full(nb, tick, dtype=np.int64),
            "confirmed": np.full(nb, params.confirm_hits <= 1),
        }
        rows_kept = {name: np.concatenate([v, born[name]]) for name, v in rows_kept.items()}
    return TrackState(tick=tick, next_id=state.next_id + nb, **rows_kept)


def confirmed_tracks(state: TrackState, dt: float, params: TrackerParams | None = None) -> Tracks:
    """The confirmed tracks of ``state`` as the ``Tracks`` port value (world frame).

    ``confidences`` is the EMA of the hits' detection confidences, fading linearly to 0
    over the type's allowed unseen time, so remembered furniture counts less and less.
    """
    params = params if params is not None else TrackerParams()
    # Slicing with ``slice(None)`` when every track is confirmed (the usual case) skips the
    # copies; the state is immutable, so sharing its arrays is safe.
    c = slice(None) if state.confirmed.all() else state.confirmed
    last_seen, types, confidences, P = state.last_seen[c], state.types[c], state.confidences[c], state.P[c]
    if not (_is(last_seen, np.int64, 1) and _is(types, np.int64, 1) and _is(confidences, np.float64, 1)
            and _is(P, np.float64, 3) and P.shape[1:] == (3, 3)
            and last_seen.shape == types.shape == confidences.shape == P.shape[:1]):
        return confirmed_tracks_reference(state, dt, params)
    fade, conf, cov, plain = _track_outputs_nb(state.tick, last_seen, types, confidences, P, float(dt),
                                               float(params.max_unseen_static_s),
                                               float(params.max_unseen_dynamic_s))
    if not plain:  # a NaN or a -0.0 to clip: np.clip's own handling of them decides
        conf = np.clip(confidences * np.clip(fade, 0.0, 1.0), 0.0, 1.0)
    x = state.x[c]
    return Tracks(
        ids=state.ids[c], types=types, kinds=state.kinds[c],
        positions=x[:, 0:2], velocities=x[:, 2:4], accelerations=x[:, 4:6],
        sizes=state.sizes[c], covariances=cov, confidences=conf, truth_ids=state.truth_ids[c],
    )


def confirmed_tracks_reference(state: TrackState, dt: float, params: TrackerParams | None = None) -> Tracks:
    """Plain numpy reference of ``confirmed_tracks`` (same arguments and results)."""
    params = params if params is not None else TrackerParams()
    # Slicing with ``slice(None)`` when every track is confirmed (the usual case) skips the
    # copies; the state is immutable, so sharing its arrays is safe.
    c = slice(None) if state.confirmed.all() else state.confirmed
    unseen_s = (state.tick - state.last_seen[c]) * dt
    max_unseen = np.where(state.types[c] == STATIC, params.max_unseen_static_s, params.max_unseen_dynamic_s)
    fade = np.clip(1.0 - unseen_s / max_unseen, 0.0, 1.0)
    x = state.x[c]
    return Tracks(
        ids=state.ids[c], types=state.types[c], kinds=state.kinds[c],
        positions=x[:, 0:2], velocities=x[:, 2:4], accelerations=x[:, 4:6],
        sizes=state.sizes[c], covariances=full_covariance(state.P[c]),
        confidences=np.clip(state.confidences[c] * fade, 0.0, 1.0),
        truth_ids=state.truth_ids[c],
    )



@njit(cache=True, error_model="numpy")
def _track_outputs_nb(tick, last_seen, types, confidences, P, dt, max_static,
                      max_dynamic):  # pragma: no cover - compiled
    """``confirmed_tracks``' fade before its clip (``1 - unseen / max_unseen``), the clipped
    confidences, ``full_covariance``, and whether every clip was plain: no NaN and no -0.0
    met it, where implementations of a clip may differ (then the caller uses ``np.clip``)."""
    n = last_seen.size
    fade = np.empty(n)
    conf = np.empty(n)
    cov = np.zeros((n, 6, 6))
    plain = True
    for i in range(n):
        unseen_s = (tick - last_seen[i]) * dt
        f = 1.0 - unseen_s / (max_static if types[i] == STATIC else max_dynamic)
        fade[i] = f
        plain &= not (np.isnan(f) or (f == 0.0 and math.copysign(1.0, f) < 0.0))
        f = 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)
        v = confidences[i] * f
        plain &= not (np.isnan(v) or (v == 0.0 and math.copysign(1.0, v) < 0.0))
        conf[i] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
        for a in range(3):
            for b in range(3):
                cov[i, 2 * a, 2 * b] = P[i, a, b]
                cov[i, 2 * a + 1, 2 * b + 1] = P[i, a, b]
    return fade, conf, cov, plain


# ----------------------------------------------------------------------------- system


class KalmanTracker(LeafSystem):
    """Batched constant-acceleration Kalman tracker (paper section 3.2.2) with
    Mahalanobis-gated Hungarian association and track life management.

    Zero ticks of latency: the ``tracks`` output at tick k is computed from the state after
    tick k-1 and the inputs at tick k (predict + associate + update); the periodic
    unrestricted update at tick k stores exactly that result (it evaluates the same cache
    entry). Once the update of tick k is stored, evaluating the output at the same time
    returns the stored tracks instead of applying the observations twice.

    Input ports:
        observations: ``Observations`` in the robot frame (abstract).
        pose_estimate: ``[x, y, theta]`` of the robot in the world frame.
    Output ports:
        tracks: confirmed ``Tracks`` in the world frame (abstract).
    """

    def __init__(self, dt: float = 0.05, params: TrackerParams | None = None) -> None:
        super().__init__()
        params = params if params is not None else TrackerParams()
        if not 1 <= params.confirm_hits <= params.confirm_window <= 30:
            raise ValueError("TrackerParams: expected 1 <= confirm_hits <= confirm_window <= 30")
        self._dt = float(dt)
        self._params = params
        self._tracks_memo: tuple[TrackState, Tracks] | None = None  # (state, its confirmed tracks)
        self._observations = self.DeclareAbstractInputPort(
            "observations", AbstractValue.Make(Observations.empty())
        )
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(TrackState.empty()))
        self._step = self.DeclareCacheEntry(
            "tracker step (state after this tick's observations)",
            ValueProducer(allocate=lambda: AbstractValue.Make(TrackState.empty()), calc=self._calc_step),
            {self.all_sources_ticket()},
        )
        self.DeclareAbstractOutputPort(
            "tracks", lambda: AbstractValue.Make(Tracks.empty()), self._calc_tracks,
            prerequisites_of_calc={self._step.ticket()},
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)
        # The same update on demand (``CalcForcedUnrestrictedUpdate``), for tests and benchmarks;
        # a Simulator never triggers forced events.
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    @property
    def params(self) -> TrackerParams:
        """The tracker's tuning."""
        return self._params

    def track_state(self, context: Context) -> TrackState:
        """All tracks (tentative included) stored in ``context``."""
        return context.get_abstract_state(self._state_index).get_value()

    @timed("tracking")
    def _calc_step(self, context: Context, value: AbstractValue) -> None:
        prev: TrackState = context.get_abstract_state(self._state_index).get_value()
        tick = tick_of(context.get_time(), self._dt)
        if prev.tick >= 0 and tick <= prev.tick:
            value.set_value(prev)  # this tick is already stored: do not apply it twice
            return
        obs = observations_to_world(self._observations.Eval(context), self._pose.Eval(context))
        value.set_value(tracker_step(prev, obs, tick, self._dt, self._params))

    def _calc_tracks(self, context: Context, output: AbstractValue) -> None:
        state = self._step.Eval(context)
        # ``confirmed_tracks`` is a pure function of the (immutable) state, and the output is
        # evaluated again after each update on the state just stored: reuse that result.
        memo = self._tracks_memo
        if memo is None or memo[0] is not state:
            memo = self._tracks_memo = (state, confirmed_tracks(state, self._dt, self._params))
        output.set_value(memo[1])

    def _update(self, context: Context, state: State) -> None:
        state.get_mutable_abstract_state(self._state_index).set_value(self._step.Eval(context))
