"""Evaluation of loop closure on a sequence with ground truth.

* **Loops.** A submap's room is the majority room of its frames (sim.json
  ``frame_room``; None when most of its frames are in no room). A loop is *true* iff its
  two submaps have the same room (twin rooms have different ids). ``precision`` = true
  loops / accepted loops; ``precision_rooms`` the same among the loops whose two
  submaps both have a room (a corridor or doorway submap has none, so even a right
  alignment of it counts as false by the rule above). ``recall`` = the share of
  sim.json's revisits found: a revisit (a later visit to a room, counted once however
  many earlier visits it has) is found when an accepted true loop joins one of its
  submaps to a submap of an earlier visit of that room. ``submap_recall`` = the share of
  submaps that have a true partner among the earlier submaps they may be matched with
  (recent neighbours left out) and got a true loop.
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


def loop_truth(
    loops: Sequence[tuple[int, int]],
    submaps: Sequence[Submap],
    stamps: np.ndarray,
    sim: dict[str, Any],
    exclude_seconds: float,
) -> dict[str, Any]:
    """Precision and recall of accepted loops (query submap index, target submap index)
    against sim.json's truth (module docstring). Returns the counts, the rates and the
    truth of each loop (``true``: list of bool, in the order given)."""
    rooms = submap_rooms(submaps, sim["frame_room"])
    visits = sim.get("visits", [])
    of_visit = submap_visits(submaps, visits) if visits else [None] * len(submaps)
    truth = [rooms[q] is not None and rooms[q] == rooms[t] for q, t in loops]
    accepted = len(loops)
    tp = sum(truth)
    # per submap: a true partner exists among the ones it may be matched with
    possible = [
        k
        for k in range(len(submaps))
        if rooms[k] is not None
        and any(rooms[j] == rooms[k] for j in queryable(list(submaps), k, stamps, exclude_seconds))
    ]
    found_submaps = {q for (q, _), ok in zip(loops, truth) if ok}
    in_rooms = [ok for (q, t), ok in zip(loops, truth) if rooms[q] and rooms[t]]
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
    return {
        "accepted": accepted,
        "true": tp,
        "false": accepted - tp,
        "precision": round(tp / accepted, 4) if accepted else None,
        "loops_in_rooms": len(in_rooms),
        "precision_rooms": round(sum(in_rooms) / len(in_rooms), 4) if in_rooms else None,
        "revisits": len(revisits),
        "revisits_found": found,
        "recall": round(found / len(revisits), 4) if revisits else None,
        "submaps_with_true_partner": len(possible),
        "submap_recall": round(len(found_submaps & set(possible)) / len(possible), 4)
        if possible
        else None,
        "loop_true": truth,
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
    """(N, 4, 4) estimate rigidly aligned to the truth (evo's Umeyama, no scale)."""
    _, Traj = _evo()
    est = Traj(poses_se3=list(estimate), timestamps=np.asarray(stamps, float))
    ref = Traj(poses_se3=list(truth), timestamps=np.asarray(stamps, float))
    est = copy.deepcopy(est)
    est.align(ref, correct_scale=False)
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
