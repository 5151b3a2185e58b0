"""Evaluation of loop closure on a sequence with ground truth.

* **Loops, by geometry** (the headline ``precision``, when the sequence has true poses).
  Each submap's cloud is placed in the world by the true pose of its anchor frame and
  reduced to the set of :data:`TRUTH_VOXEL` (0.2 m) voxels it occupies. The
  *co-visibility* of two submaps is the share of the smaller set that the other also
  occupies, ``|V_a ∩ V_b| / min(|V_a|, |V_b|)``. A loop is *true* iff its submaps are
  co-visible by at least :data:`TRUTH_OVERLAP` (0.2: they see the same stretch of the
  building) **and** its relative pose is within :data:`POSE_OK_M` and
  :data:`POSE_OK_DEG` of the truth (a right place with a wrong pose is a wrong
  constraint). Twin rooms stand elsewhere in the world, so a twin taken for its twin
  is false; a corridor or doorway submap joined to the right earlier stretch is true.
* **Loops, by rooms** (``precision_room_rule``; the only rule without true poses). A
  submap's room is the majority room of its frames (sim.json ``frame_room``; None when
  most of its frames are in no room), and a loop is true iff its two submaps have the
  same room (twin rooms have different ids). ``precision_rooms`` is the same among the
  loops whose two submaps both have a room (by this rule even a right alignment of a
  corridor submap counts as false, which is why geometry decides when it can).
* **Recall.** ``recall`` = the share of sim.json's revisits found: a revisit (a later
  visit to a room, counted once however many earlier visits it has) is found when an
  accepted true loop joins one of its submaps to a submap of an earlier visit of that
  room. ``submap_recall`` = the share of submaps that have a true partner among the
  earlier submaps they may be matched with (recent neighbours left out; a partner is
  co-visible by :data:`TRUTH_OVERLAP` under the geometric rule, in the same room under
  the room rule) and got a true loop.
* **Trajectory.** ATE: RMSE of the positions after a rigid (SE(3), no scale) alignment
  to the ground truth; RPE: RMSE of the relative translation error over 1 m of travel.
  Both by ``evo`` (installed with ``semloc[loop]``).
"""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DependencyError
from ..geometry.voxels import shared_fraction as covisibility
from ..geometry.voxels import voxel_set
from .submaps import Submap, queryable


def submap_rooms(submaps: Sequence[Submap], frame_room: Sequence[str | None]) -> list[str | None]:
    """The majority room of each submap's frames (None: most frames in no room)."""
    out = []
    for s in submaps:
        c = Counter(frame_room[i] for i in s.frames)
        out.append(c.most_common(1)[0][0])
    return out


def submap_visits(submaps: Sequence[Submap], visits: Sequence[dict]) -> list[int | None]:
    """The visit (index into sim.json's visits) holding most of each submap's frames."""
    out: list[int | None] = []
    for s in submaps:
        best, most = None, 0
        for k, v in enumerate(visits):
            n = len(range(max(s.first, int(v["first"])), min(s.last, int(v["last"])) + 1))
            if n > most:
                best, most = k, n
        out.append(best)
    return out


#: voxel (m) of the ground-truth co-visibility of two submaps
TRUTH_VOXEL = 0.2


def world_voxels(points: np.ndarray, pose: np.ndarray, voxel: float = TRUTH_VOXEL) -> np.ndarray:
    """The voxels that ``points`` (M, 3), in a submap's anchor frame, occupy once placed
    in the world by ``pose`` (4, 4): (K,) sorted unique int64 keys
    (:func:`semloc.geometry.voxels.voxel_set`); :func:`covisibility` of two such sets is
    ``|a ∩ b| / min(|a|, |b|)``."""
    return voxel_set(points, pose, voxel)


#: co-visibility from which two submaps see the same place (module docstring)
TRUTH_OVERLAP = 0.2


def covisibility_matrix(voxels: Sequence[np.ndarray]) -> np.ndarray:
    """(N, N) symmetric co-visibility of every pair of submaps (ones on the diagonal)."""
    n = len(voxels)
    out = np.eye(n)
    for i in range(n):
        for j in range(i):
            out[i, j] = out[j, i] = covisibility(voxels[i], voxels[j])
    return out


def loop_truth(
    loops: Sequence[tuple[int, int]],
    submaps: Sequence[Submap],
    stamps: np.ndarray,
    sim: dict[str, Any],
    exclude_seconds: float,
    *,
    covisible: np.ndarray | None = None,
    pose_ok: Sequence[bool] | None = None,
) -> dict[str, Any]:
    """Precision and recall of accepted loops (query submap index, target submap index)
    against the truth (module docstring). covisible: (N, N) :func:`covisibility_matrix`
    of the submaps at their true poses, and pose_ok: per loop, its pose within the
    tolerance; with both, geometry decides (``rule`` "covisibility"), else the rooms
    (``rule`` "rooms"). Returns the counts, the rates and the truth of each loop
    (``loop_true``: list of bool, in the order given)."""
    rooms = submap_rooms(submaps, sim["frame_room"])
    visits = sim.get("visits", [])
    of_visit = submap_visits(submaps, visits) if visits else [None] * len(submaps)
    by_rooms = [rooms[q] is not None and rooms[q] == rooms[t] for q, t in loops]
    geometric = covisible is not None and pose_ok is not None
    if geometric:
        assert covisible is not None and pose_ok is not None
        if len(pose_ok) != len(loops):
            raise ValueError(f"pose_ok: expected {len(loops)} values, found {len(pose_ok)}")
        truth = [
            bool(covisible[q, t] >= TRUTH_OVERLAP and ok) for (q, t), ok in zip(loops, pose_ok)
        ]

        def partner(k: int, j: int) -> bool:
            return bool(covisible[k, j] >= TRUTH_OVERLAP)
    else:
        truth = by_rooms

        def partner(k: int, j: int) -> bool:
            return rooms[k] is not None and rooms[j] == rooms[k]

    accepted = len(loops)
    tp = sum(truth)
    # per submap: a true partner exists among the ones it may be matched with
    possible = [
        k
        for k in range(len(submaps))
        if any(partner(k, j) for j in queryable(list(submaps), k, stamps, exclude_seconds))
    ]
    found_submaps = {q for (q, _), ok in zip(loops, truth) if ok}
    in_rooms = [ok for (q, t), ok in zip(loops, by_rooms) if rooms[q] and rooms[t]]
    # one revisit per later visit of a room (sim.json lists it once per earlier visit)
    revisits = sorted({int(r["visit"]) for r in sim.get("revisits", [])})
    found = 0
    for vi in revisits:
        room = visits[vi]["room"]
        earlier = {k for k, v in enumerate(visits) if v["room"] == room and k < vi}
        hit = any(
            ok and of_visit[q] == vi and of_visit[t] in earlier for (q, t), ok in zip(loops, truth)
        )
        found += bool(hit)

    def rate(a: int, b: int) -> float | None:
        return round(a / b, 4) if b else None

    return {
        "rule": "covisibility" if geometric else "rooms",
        "accepted": accepted,
        "true": tp,
        "false": accepted - tp,
        "precision": rate(tp, accepted),
        "precision_room_rule": rate(sum(by_rooms), accepted),
        "loops_in_rooms": len(in_rooms),
        "precision_rooms": rate(sum(in_rooms), len(in_rooms)),
        "revisits": len(revisits),
        "revisits_found": found,
        "recall": rate(found, len(revisits)) if revisits else None,
        "submaps_with_true_partner": len(possible),
        "submap_recall": rate(len(found_submaps & set(possible)), len(possible)),
        "loop_true": truth,
        "loop_covisibility": [round(float(covisible[q, t]), 4) for q, t in loops]
        if covisible is not None
        else None,
        "submap_rooms": rooms,
    }


#: a loop whose pose is within these of the truth is right (precision_pose)
POSE_OK_M = 0.5
POSE_OK_DEG = 10.0


def loop_pose_errors(constraints, truth: np.ndarray) -> list[dict[str, Any]]:
    """Per loop constraint: the error of its pose against the true relative pose of its
    two anchors (``inv(G_target) @ G_query``), in degrees and metres, and ``ok`` (within
    :data:`POSE_OK_M` and :data:`POSE_OK_DEG`). truth: (N, 4, 4) true poses."""
    from ..geometry import pose_error

    out = []
    for c in constraints:
        q, t = c.frames
        rel = np.linalg.inv(truth[t]) @ truth[q]
        deg, m = pose_error(c.pose, rel)
        ok = bool(m <= POSE_OK_M and deg <= POSE_OK_DEG)
        out.append({"deg": round(deg, 3), "m": round(m, 4), "ok": ok})
    return out


def _evo():
    try:
        from evo.core import metrics
        from evo.core.trajectory import PoseTrajectory3D
    except ImportError:
        raise DependencyError("trajectory metrics need evo: pip install 'semloc[loop]'") from None
    return metrics, PoseTrajectory3D


def aligned(estimate: np.ndarray, truth: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """(N, 4, 4) estimate rigidly aligned to the truth (evo's Umeyama, no scale). A
    trajectory whose positions span no plane (one frame, standing still, a straight
    line) fixes no rotation: it is only moved so that its centroid meets the truth's."""
    _, Traj = _evo()
    est = Traj(poses_se3=list(estimate), timestamps=np.asarray(stamps, float))
    ref = Traj(poses_se3=list(truth), timestamps=np.asarray(stamps, float))
    est = copy.deepcopy(est)
    try:
        est.align(ref, correct_scale=False)
    except Exception:  # evo's GeometryException: degenerate covariance
        out = np.array(estimate, dtype=np.float64, copy=True)
        out[:, :3, 3] += np.asarray(truth)[:, :3, 3].mean(axis=0) - out[:, :3, 3].mean(axis=0)
        return out
    return np.stack(est.poses_se3)


def trajectory_errors(
    estimate: np.ndarray, truth: np.ndarray, stamps: np.ndarray, rpe_delta: float = 1.0
) -> dict[str, float]:
    """ATE (m, RMSE after rigid alignment) and RPE (m per ``rpe_delta`` m, RMSE) of an
    estimate (N, 4, 4) against the truth (N, 4, 4), by evo."""
    metrics, Traj = _evo()
    stamps = np.asarray(stamps, dtype=float)
    ref = Traj(poses_se3=list(truth), timestamps=stamps)
    est = Traj(poses_se3=list(aligned(estimate, truth, stamps)), timestamps=stamps)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    out = {"ate": float(ape.get_statistic(metrics.StatisticsType.rmse))}
    try:
        rpe = metrics.RPE(
            metrics.PoseRelation.translation_part,
            delta=rpe_delta,
            delta_unit=metrics.Unit.meters,
            all_pairs=False,
        )
        rpe.process_data((ref, est))
        out["rpe"] = float(rpe.get_statistic(metrics.StatisticsType.rmse))
    except Exception:  # a trajectory shorter than rpe_delta has no pair
        out["rpe"] = float("nan")
    return out


def topdown_png(
    truth: np.ndarray | None,
    before: np.ndarray,
    after: np.ndarray,
    loops: Sequence[tuple[int, int]],
    loop_true: Sequence[bool | None],
    rejected: Sequence[bool],
) -> bytes:
    """Top-down (x, y) plot: ground truth (grey), odometry (before) and optimised (after)
    positions, (N, 4, 4) each, and the accepted loops (frame pairs) drawn on the optimised
    trajectory: true green, false red, unknown blue; dashed when the graph rejected it."""
    from ..evaluate.report import _mpl, _png

    plt = _mpl()
    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    if truth is not None:
        ax.plot(truth[:, 0, 3], truth[:, 1, 3], "-", color="#999999", lw=2.5, alpha=0.6,
                label="ground truth")  # fmt: skip
    ax.plot(before[:, 0, 3], before[:, 1, 3], "--", color="#d08020", lw=1.0, label="odometry")
    ax.plot(after[:, 0, 3], after[:, 1, 3], "-", color="#2060c0", lw=1.0, label="optimised")
    colours = {True: "#1a9a30", False: "#d02020", None: "#4040ff"}
    drawn = set()
    for (a, b), ok, rej in zip(loops, loop_true, rejected):
        label = {True: "true loop", False: "false loop", None: "loop"}[ok]
        if rej:
            label += " (rejected)"
        ax.plot(
            [after[a, 0, 3], after[b, 0, 3]],
            [after[a, 1, 3], after[b, 1, 3]],
            ":" if rej else "-",
            color=colours[ok],
            lw=1.8,
            label=None if label in drawn else label,
        )
        drawn.add(label)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Trajectory before and after loop closure (aligned to the ground truth)")
    return _png(fig)
