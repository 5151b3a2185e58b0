"""The ``db query --json`` document of one :class:`semloc.matching.matcher.Match`."""

from __future__ import annotations

from typing import Any

import numpy as np

from .config import preset_name

QUERY_FORMAT = "semloc-query/2"

# key suffixes of the per-descriptor scores: z_sw / z_swp (and z_swd for boswd)
_SHORT = {"bosw": "sw", "boswp": "swp", "boswd": "swd"}


def _round_or_none(x: float, digits: int = 4) -> float | None:
    return round(float(x), digits) if np.isfinite(x) else None


def query_document(match: Any) -> dict[str, Any]:
    """The JSON document of ``match`` (docs/formats.md, ``semloc db query --json``).

    Keys: format, query, match (place or None), accepted, ratio, candidates (best
    first: scan, place, z_sw, z_swp, L_sw, L_swp, L, score, z_/L_ of further
    descriptors, ``verified`` {inliers, fraction} when verified by RANSAC, ``graph``
    when graph-matched, ``aligned`` {object_overlap, covisible_overlap} when aligned on
    the clouds), pose (4x4 query -> matched scan when accepted with one), inliers,
    match_scan, margin, verification (RANSAC of the best candidate), refinement (ICP),
    scans (how many stored scans were compared), preset, config (the whole tree).
    """
    scores, decision, config, names = match.scores, match.decision, match.config, match.names
    candidates = []
    short = {d: _SHORT.get(d, d) for d in scores.z}
    for r in decision.order.tolist():
        scan, place, _ = names[int(r)]
        c: dict[str, Any] = {"scan": scan, "place": place}
        c.update({f"z_{short[d]}": float(z[r]) for d, z in scores.z.items()})
        c.update({f"L_{short[d]}": scores.likelihood_at(d, r) for d in scores.z})
        c["L"] = scores.joint_at(r)
        c["score"] = float(decision.score[r])
        if r in decision.verified:
            v = decision.verified[r]
            c["verified"] = {"inliers": int(v.inliers), "fraction": float(v.fraction)}
        if r in decision.graph:
            g = decision.graph[r]
            c["graph"] = {"similarity": round(float(g.similarity), 4), "pairs": len(g.pairs)}
        if r in decision.screened:
            a = decision.screened[r]
            c["aligned"] = {
                "object_overlap": _round_or_none(a.object_overlap),
                "covisible_overlap": _round_or_none(a.covisible_overlap),
            }
        candidates.append(c)
    best = decision.best
    accepted = match.accepted
    v = decision.verification
    pose = match.pose
    verification = None
    if v is not None and best is not None and best in decision.verified:
        verification = {
            "scan": names[int(best)][0],
            "inliers": int(v.inliers),
            "fraction": float(v.fraction),
            "rmse": _round_or_none(v.rmse, 6),
        }
    refinement = None
    if decision.refinement is not None:
        r = decision.refinement
        refinement = {
            "method": config.align.method,
            "overlap": round(float(r.overlap), 4),
            "object_overlap": _round_or_none(r.object_overlap),  # what the decision uses
            "covisible_overlap": _round_or_none(r.covisible_overlap),
            "shared": _round_or_none(decision.shared),
            "seen_shared": _round_or_none(decision.seen_shared),
            "walls": _round_or_none(decision.walls),
            "rmse": float(r.rmse),  # NaN when no pairs: print_json writes null
            "iterations": int(r.iterations),
            "converged": bool(r.converged),
        }
    return {
        "format": QUERY_FORMAT,
        "query": match.query,
        "match": match.place,
        "accepted": accepted,
        "ratio": float(decision.ratio),
        "candidates": candidates,
        "pose": None if pose is None else pose.tolist(),
        "inliers": int(v.inliers) if (accepted and v is not None) else None,
        "match_scan": match.scan,
        "margin": float(decision.margin),
        "verification": verification,
        "refinement": refinement,
        "scans": len(scores.rows),
        "preset": preset_name(config),
        "config": config.to_json(),
    }
