"""Tables, plots and the self-contained HTML report (matplotlib imported lazily)."""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..labels import N_WORDS, WORDS
from ..types import Objects
from .protocol import Evaluation, pr_curve


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _mpl().close(fig)
    return buf.getvalue()


def acceptance_statistic(config) -> str:
    """What a method's acceptance thresholds: the verified inlier fraction, the score
    margin, or the paper's likelihood ratio."""
    if config.verify.top > 0:
        return "fraction"
    if config.accept.rule == "margin":
        return "margin"
    return "graph" if config.shortlist.graph_top > 0 else "ratio"


def pr_curve_png(ev: Evaluation) -> bytes:
    """Precision-recall of acceptance per method, as its threshold sweeps (PNG bytes)."""
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for name, outs in ev.outcomes.items():
        stat = acceptance_statistic(ev.configs[name])
        c = pr_curve(outs, stat)
        if not c["recall"]:
            continue
        ax.plot(c["recall"], c["precision"], label=f"{name} ({stat})")
        acc = [o for o in outs if o.accepted]
        if acc:
            tp = sum(o.predicted == o.place for o in acc)
            pos = max(sum(o.case == "revisit" for o in outs), 1)
            ax.plot([tp / pos], [tp / len(acc)], "o", color=ax.lines[-1].get_color())
    ax.set_xlabel("recall (true places accepted)")
    ax.set_ylabel("precision (accepted that are right)")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(loc="lower left", fontsize=8)
    ax.set_title("Acceptance over the threshold (dot: operating point)")
    return _png(fig)


def topdown_png(
    points: np.ndarray,
    words: np.ndarray,
    objects: Objects,
    edges: np.ndarray,
    title: str = "",
    max_points: int = 60000,
) -> bytes:
    """Top-down view of a labelled scan: points by word, object spheres, pair links.

    points: (N, 3); words: (N,) word index (-1: no word, drawn grey); edges: (E, 3).
    """
    plt = _mpl()
    rng = np.random.default_rng(0)
    sel = rng.choice(len(points), size=min(max_points, len(points)), replace=False)
    p, w = points[sel], words[sel]
    cmap = plt.get_cmap("tab20", N_WORDS)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    none = w < 0
    ax.scatter(p[none, 0], p[none, 1], s=0.3, c="#cccccc", linewidths=0)
    ax.scatter(p[~none, 0], p[~none, 1], s=0.6, c=cmap(w[~none] % 20), linewidths=0)
    for k in range(len(objects)):
        cx, cy = objects.centers[k, :2]
        color = cmap(objects.words[k] % 20)
        ax.add_patch(plt.Circle((cx, cy), objects.radii[k], fill=False, lw=0.6, color=color))
        ax.text(cx, cy, WORDS[int(objects.words[k])], fontsize=5, ha="center", va="center")
    for a, b, _ in edges:
        ca, cb = objects.centers[int(a)], objects.centers[int(b)]
        ax.plot([ca[0], cb[0]], [ca[1], cb[1]], "-", color="k", lw=0.5, alpha=0.6)
    ax.set_aspect("equal")
    ax.set_title(title or "top-down view: objects (circles) and word pairs (lines)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return _png(fig)


def table_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Rows ``[method, correct, incorrect, accuracy, recall@1, false accept new]``."""
    rows = []
    for name, e in summary["descriptors"].items():
        acc = e["accuracy"]
        rows.append(
            [
                name,
                str(e["correct"]),
                str(e["incorrect"]),
                "-" if acc is None else f"{100 * acc:.1f}%",
                "-" if "recall@1" not in e else f"{100 * e['recall@1']:.1f}%",
                "-" if "false_accept_new" not in e else f"{100 * e['false_accept_new']:.1f}%",
            ]
        )
    return rows


TABLE_HEAD = ["method", "correct", "incorrect", "accuracy", "recall@1", "false accept (new)"]


def facet_keys(summary: dict[str, Any]) -> list[str]:
    """The ``by_<facet>`` keys (lighting, viewpoint, twins, ...) a summary holds."""
    first = next(iter(summary["descriptors"].values()), {})
    return [k for k in first if k.startswith("by_") and k not in ("by_case", "by_condition")]


def condition_rows(summary: dict[str, Any], key: str = "by_condition") -> tuple[list[str], list]:
    """Accuracy per method (rows) and per condition or case (columns)."""
    methods = list(summary["descriptors"])
    conds: list[str] = sorted({c for e in summary["descriptors"].values() for c in e[key]})
    rows = []
    for m in methods:
        e = summary["descriptors"][m][key]
        cells = []
        for c in conds:
            v = e.get(c)
            cells.append(
                "-"
                if not v
                else f"{100 * v['accuracy']:.1f}% ({v['correct']}/{v['correct'] + v['incorrect']})"
            )
        rows.append([m, *cells])
    return ["method", *conds], rows


CELL_FACETS = ("lighting", "viewpoint", "twins")


def add_cells(summary: dict[str, Any], outcomes: dict[str, Sequence[Any]]) -> None:
    """Accuracy of each method per combination of the facets the queries have (lighting
    x viewpoint x twins), as ``summary["descriptors"][m]["cells"]`` (keys like
    ``"dim / door / aliased"``) and ``summary["cell_facets"]``. outcomes: per method, its
    :class:`~semloc.evaluate.protocol.QueryOutcome` list."""
    facets = [f for f in CELL_FACETS if any(f in o.facets for v in outcomes.values() for o in v)]
    if not facets:
        return
    summary["cell_facets"] = facets
    for name, outs in outcomes.items():
        groups: dict[str, list[Any]] = {}
        for o in outs:
            groups.setdefault(" / ".join(o.facets.get(f, "none") for f in facets), []).append(o)
        cells = {}
        for k, v in sorted(groups.items()):
            c = sum(o.correct for o in v)
            cells[k] = {"correct": c, "incorrect": len(v) - c, "accuracy": round(c / len(v), 4)}
        if name in summary["descriptors"]:
            summary["descriptors"][name]["cells"] = cells


def cell_rows(summary: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Rows: one per facet combination (lighting / viewpoint / twins), a column per method
    (correct of the queries); ([], []) when the summary has no cells."""
    methods = [m for m, e in summary["descriptors"].items() if "cells" in e]
    if not methods:
        return [], []
    keys = sorted({k for m in methods for k in summary["descriptors"][m]["cells"]})
    head = [" x ".join(summary.get("cell_facets", ["cell"])), "queries", *methods]
    rows = []
    for k in keys:
        first = next(summary["descriptors"][m]["cells"][k] for m in methods
                     if k in summary["descriptors"][m]["cells"])  # fmt: skip
        row = [k, str(first["correct"] + first["incorrect"])]
        for m in methods:
            v = summary["descriptors"][m]["cells"].get(k)
            row.append("-" if v is None else f"{v['correct']}/{v['correct'] + v['incorrect']}")
        rows.append(row)
    return head, rows


def report_tables(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """(key, title) of the tables after Table I: by case, then by each facet, or by
    condition when there are no facets (on simulated scans the condition is the
    lighting: one table, not two)."""
    facets = facet_keys(summary)
    tables = [("by_case", "By case")]
    if not facets:
        tables.append(("by_condition", "By condition"))
    tables += [(k, f"By {k[3:]}") for k in facets]
    return tables


def _html_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def html_head(title: str) -> list[str]:
    """The opening lines of a self-contained semloc HTML page titled ``title``: doctype,
    the shared style sheet, and the heading (the caller closes with ``</body></html>``)."""
    return [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;"
        "padding:0 1em;color:#222}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:4px 10px;text-align:right}"
        "td:first-child,th:first-child{text-align:left}th{background:#f3f3f3}"
        "img{max-width:100%;border:1px solid #eee;margin:0.5em 0}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]


def html_report(
    summary: dict[str, Any],
    images: Sequence[tuple[str, bytes]],
    title: str = "semloc evaluation",
    notes: Sequence[str] = (),
) -> str:
    """A self-contained HTML page (images inlined as data URIs)."""
    parts = [
        *html_head(title),
        f"<p>{summary['queries']} leave-one-out queries: each scan against all the others. "
        "A query whose place has no other scan is correct only when called a new place.</p>",
        "<h2>Accuracy (Table I)</h2>",
        _html_table(TABLE_HEAD, table_rows(summary)),
    ]
    for key, name in report_tables(summary):
        parts += [f"<h2>{html.escape(name)}</h2>", _html_table(*condition_rows(summary, key))]
    head, rows = cell_rows(summary)
    if rows:
        parts += [f"<h2>Every method by {html.escape(head[0])}</h2>", _html_table(head, rows)]
    parts += [f"<p>{html.escape(n)}</p>" for n in notes]
    for caption, png in images:
        parts += [f"<h2>{html.escape(caption)}</h2>", _img(png, caption)]
    parts.append("</body></html>")
    return "\n".join(parts)


def _label_palette() -> np.ndarray:
    """(38, 3) uint8 colours for sunrgbd37 ids (0: black)."""
    plt = _mpl()
    cmap = plt.get_cmap("tab20")
    cmap2 = plt.get_cmap("tab20b")
    cols = [(0.0, 0.0, 0.0)] + [cmap(k % 20)[:3] if k < 20 else cmap2(k % 20)[:3]
                                for k in range(37)]  # fmt: skip
    return (np.asarray(cols) * 255).astype(np.uint8)


def frames_png(scan_dirs: Sequence[Any], n: int = 3) -> bytes:
    """A strip of ``n`` rendered frames (from scans of different lightings when there
    are), each beside its simulated segmentation (argmax of semantics/) and the ground
    truth (labels/) in one palette (PNG bytes)."""
    from pathlib import Path

    from ..io.images import read_index_image, read_rgb
    from ..io.scan import read_scan_info
    from ..io.semantics import read_probs
    from .segmentation import labels_at

    picked, seen = [], set()
    for s in scan_dirs:
        cond = read_scan_info(s).condition
        if cond not in seen and (Path(s) / "semantics").is_dir():
            picked.append(Path(s))
            seen.add(cond)
        if len(picked) == n:
            break
    plt = _mpl()
    pal = _label_palette()
    fig, axes = plt.subplots(max(len(picked), 1), 3, figsize=(9, 2.4 * max(len(picked), 1)),
                             squeeze=False)  # fmt: skip
    for row, scan in zip(axes, picked):
        rgbs = sorted((scan / "rgb").glob("*.png"))
        k = len(rgbs) // 2
        stem = rgbs[k].stem
        probs = read_probs(scan / "semantics" / f"{stem}.npz")
        seg = probs.argmax(axis=2) + 1
        gt = read_index_image(scan / "labels" / f"{stem}.png")
        gt = labels_at(gt, (seg.shape[1], seg.shape[0]))
        cond = read_scan_info(scan).condition
        for ax, img, title in zip(
            row,
            (read_rgb(rgbs[k]), pal[seg], pal[np.clip(gt, 0, 37)]),
            (f"{scan.name} ({cond})", "simulated segmentation", "ground truth"),
        ):
            ax.imshow(img)
            ax.set_title(title, fontsize=8)
            ax.axis("off")
    return _png(fig)


def confusion_png(cm: np.ndarray) -> bytes:
    """Row-normalised confusion matrix (38, 38) of sunrgbd37 labels, classes present only."""
    from ..labels import SUNRGBD37

    plt = _mpl()
    rows = cm[1:, 1:].astype(np.float64)
    present = np.flatnonzero(cm[1:].sum(axis=1) > 0)
    sub = rows[np.ix_(present, present)]
    sub = sub / np.maximum(sub.sum(axis=1, keepdims=True), 1)
    names = [SUNRGBD37[i] for i in present]
    fig, ax = plt.subplots(figsize=(0.28 * len(names) + 2, 0.28 * len(names) + 1.5))
    ax.imshow(sub, cmap="viridis", vmin=0, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=6)
    ax.set_yticks(range(len(names)), names, fontsize=6)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    return _png(fig)
