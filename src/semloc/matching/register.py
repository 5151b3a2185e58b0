"""Global registration of two gravity-aligned labelled clouds by correlating top-down
semantic maps (pure).

The object-centre RANSAC (:mod:`semloc.matching.verify`) needs objects that were
extracted alike in both scans; a fused cloud's objects are often fragments, merged or
missing, and its centres move with the part of an object that was seen. This search needs
only the labelled points. Both clouds are projected along their ``up`` axis onto a grid
of ``cell`` metres; each cell holds three channels:

- wall: 1 where wall points fall (the room's outline pins the translation);
- objects: 1 where any object point falls (non-structure labels, whatever the class);
- labels: sum over the object classes present of ``exp(i phi_c)``, a fixed random phase
  per class, so that ``Re(conj(Q) D)`` counts cells where the same class is present in
  both (different classes cancel on average).

For every yaw on a ``yaw_step`` grid the query's maps are rotated and correlated with the
target's (smoothed by a 3 x 3 binomial kernel) over all translations at once, by FFT:

    S(yaw, t) = sum_ch w_ch / n_ch * sum_x Q_ch(R_yaw x) D_ch(x + t),

``n_ch`` being the query's occupied cells in the channel. The best ``hypotheses`` peaks
at least ``min_yaw`` degrees or ``min_shift`` metres apart become 4-DoF poses (the
height offset from the floors), for ICP to refine.

S counts what the two maps share, so two partial views of one room (each saw a part of
it, and they overlap in a strip) score low at their true pose: most of the query lies
where the target saw nothing. A pose that lays the query's part over the target's part
(walls on walls, furniture on furniture, as two rooms of one kind allow) scores higher.
So ``seen_hypotheses`` more peaks come from S judged against what the target could have
seen there. The target's *footprint* F is the set of cells any of its points fall in,
holes up to twice ``seen_close`` metres closed (smoothed like D); O_y is the query's
occupied cells (wall or object) turned by ``yaw``, n_O of them:

    V(yaw, t) = 1 / n_O * sum_x O_y(x) F(x + t)          (the share of the query inside)
    S_seen(yaw, t) = S(yaw, t) / max(V(yaw, t), min_seen)

i.e. how well the query matches where the target saw the room; ``min_seen`` keeps a pose
that leaves almost all of the query outside from winning on the little left inside.
Both are correlations, taken by FFT with S.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from .._optional import OptionalKernels
from ..configs import check
from ..errors import ShapeError, check_shape
from ..geometry import plane_frame, unique_values
from ..geometry.footprint import footprint_mask
from ..labels import CEILING, FLOOR, WALL


@dataclass(frozen=True)
class RegisterConfig:
    """cell: grid cell, metres; yaw_step: degrees between tried yaws; hypotheses: poses
    returned from the peaks of S; seen_hypotheses: poses added from the peaks of S_seen
    (module doc; 0: none); min_seen: its floor of the query's share inside the target's
    footprint; seen_close: holes in the footprint up to twice this wide (metres) are
    closed; min_yaw / min_shift: two hypotheses differ by at least this yaw (degrees) or
    lay the source's centre at least this far apart (metres); wall_weight /
    object_weight / label_weight: weight of each channel in the score; seed: of the
    class phases.

    seen_hypotheses 1 and min_seen 0.2 were chosen on two partial-view development sets
    (docs/benchmarks.md, "Partial views: registration judged where the target saw")."""

    cell: float = 0.15
    yaw_step: float = 5.0
    hypotheses: int = 2
    seen_hypotheses: int = 1
    min_seen: float = 0.2
    seen_close: float = 0.3
    min_yaw: float = 20.0
    min_shift: float = 0.6
    wall_weight: float = 1.0
    object_weight: float = 1.0
    label_weight: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        # the maps of every yaw are kept: finer than 5 cm a room's would not fit in memory
        check(self.cell >= 0.05, f"register.cell={self.cell!r} must be >= 0.05 (metres)")
        # every yaw's maps are kept: finer than half a degree they outgrow memory
        check(0.5 <= self.yaw_step <= 180, "register.yaw_step must lie in [0.5, 180] (degrees)")
        check(self.hypotheses >= 1, "register.hypotheses must be >= 1")
        check(self.seen_hypotheses >= 0, "register.seen_hypotheses must be >= 0")
        check(0 < self.min_seen <= 1, "register.min_seen must lie in (0, 1]")
        check(self.seen_close >= 0, "register.seen_close must be >= 0")
        check(self.min_yaw >= 0 and self.min_shift >= 0, "register min_yaw, min_shift >= 0")
        check(min(self.wall_weight, self.object_weight, self.label_weight) >= 0,
              "register weights must be >= 0")  # fmt: skip


@dataclass
class Hypothesis:
    """pose: (4, 4) source -> target; score: S of the peak, or S_seen when ``seen``
    (the hypothesis comes from the footprint-judged score, module doc); yaw: degrees."""

    pose: np.ndarray
    score: float
    yaw: float
    seen: bool = False  # from S_seen


def _floor_height(h: np.ndarray, labels: np.ndarray) -> float:
    floor = h[labels == FLOOR]
    if len(floor) >= 50:
        return float(np.median(floor))
    return float(np.percentile(h, 2)) if len(h) else 0.0


def _phases(seed: int, n: int = 64) -> np.ndarray:
    return np.exp(1j * np.random.default_rng(seed).uniform(0, 2 * math.pi, n))


def _unique_cells(idx: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of (cell index (K, 2), label (K,)): indices (U, 2), labels (U,)."""
    if len(idx) == 0:
        return idx.reshape(0, 2), labels[:0]
    lo = idx.min(axis=0)
    span = idx.max(axis=0) - lo + 1
    key = ((idx[:, 0] - lo[0]) * span[1] + (idx[:, 1] - lo[1])) * 64 + labels % 64
    u = unique_values(key)
    lab = u % 64
    cell = u // 64
    return np.column_stack([cell // span[1] + lo[0], cell % span[1] + lo[1]]), lab


def _rasterise(
    idx: np.ndarray,
    labels: np.ndarray,
    shape: tuple[int, int],
    phases: np.ndarray,
    wall_weight: float = 1.0,
    object_weight: float = 1.0,
) -> np.ndarray:
    """(2, H, W) complex64 maps from distinct (cell, label) rows: idx (K, 2) row and
    column, labels (K,). Map 0 packs two real channels, ``wall_weight`` on walls plus
    ``1j * object_weight`` on object cells, so that ``Re(conj(Q0) D0)`` adds the wall
    and the object correlations; map 1 is the class-phase channel. Rows outside the
    grid are dropped."""
    out = np.zeros((2, *shape), np.complex64)
    ok = (idx[:, 0] >= 0) & (idx[:, 0] < shape[0]) & (idx[:, 1] >= 0) & (idx[:, 1] < shape[1])
    r, c, lab = idx[ok, 0], idx[ok, 1], labels[ok]
    wall = lab == WALL
    obj = ~np.isin(lab, (WALL, FLOOR, CEILING)) & (lab > 0)
    out[0, r[wall], c[wall]] = wall_weight
    out[0, r[obj], c[obj]] += 1j * object_weight
    np.add.at(out[1], (r[obj], c[obj]), phases[lab[obj] % len(phases)].astype(np.complex64))
    return out


_KERNELS = OptionalKernels.of_module("semloc.matching._register_kernels")

#: within the block, maps are rasterised by numpy (tests compare the two paths)
numpy_maps = _KERNELS.off


def _cell_maps(cells: np.ndarray, labels: np.ndarray, shape: tuple[int, int],
               phases: np.ndarray) -> np.ndarray:  # fmt: skip
    """:func:`_rasterise` of the distinct rows of (cells (K, 2), labels (K,)), which may
    repeat: one compiled pass with numba, else :func:`_unique_cells` first (the same
    maps, bit for bit)."""
    kernels = _KERNELS.get()
    # the kernel gathers labels in a 64-bit mask and reads one phase per bit
    if kernels is None or _KERNELS.switched_off or len(phases) != 64:
        return _rasterise(*_unique_cells(cells, labels), shape, phases)
    return kernels.raster_cells(
        np.ascontiguousarray(cells, np.int64), np.ascontiguousarray(labels, np.int64),
        shape[0], shape[1], phases.astype(np.complex64), 1.0, 1.0, WALL, FLOOR, CEILING,
    )  # fmt: skip


def _smooth(grid: np.ndarray) -> np.ndarray:
    """A 3 x 3 binomial blur of the last two axes (the grids are zero-padded)."""
    g = grid
    for axis in (-2, -1):
        g = 0.5 * g + 0.25 * (np.roll(g, 1, axis=axis) + np.roll(g, -1, axis=axis))
    return g


class Source:
    """The source side of :func:`register`, prepared once and reused for every target:
    its distinct (half-cell, label) pairs about its centroid in the plane of ``up``,
    its floor height, and the spectra of its turned maps per grid shape (the last
    :data:`_SPECTRA_KEPT` shapes are kept; grids are rounded up to 32 cells so that
    targets of one size share them).

    points: (N, 3); labels: (N,) sunrgbd37 ids; up: (3,) (z when None).
    """

    def __init__(
        self,
        points: np.ndarray,
        labels: np.ndarray,
        up: np.ndarray | None = None,
        config: RegisterConfig | None = None,
    ) -> None:
        self.config = config or RegisterConfig()
        sp = np.asarray(points, np.float64)
        check_shape("source_points", sp, (None, 3))
        sl = np.asarray(labels).ravel().astype(np.int64)
        check_shape("source_labels", sl, (len(sp),))
        self.B = plane_frame(up)
        s3 = sp @ self.B.T
        keep = _useful(sl)
        self.usable = bool(keep.any())
        self.floor = _floor_height(s3[:, 2], sl)
        self.phases = _phases(self.config.seed)
        cell = self.config.cell
        half = cell / 2
        qi, self.qlab = _unique_cells(np.floor(s3[keep, :2] / half).astype(np.int64), sl[keep])
        qxy = (qi + 0.5) * half
        self.centre = qxy.mean(axis=0) if len(qxy) else np.zeros(2)
        self.qxy = qxy - self.centre
        r = float(np.sqrt((self.qxy**2).sum(axis=1)).max()) if len(qxy) else 0.0
        self.radius = r + cell
        self.nq = math.ceil(2 * self.radius / cell) + 1
        self._spectra: dict[tuple, np.ndarray] = {}
        self._small: dict[float, np.ndarray] = {}
        self._occupied: dict[float, np.ndarray] = {}
        self._occupied_spectra: dict[tuple, np.ndarray] = {}
        self._lock = threading.Lock()  # the caches above are filled from threads

    def maps(self, yaw: float, shape: tuple[int, int]) -> np.ndarray:
        """(2, H, W) complex64 source maps turned by ``yaw`` (radians), each channel
        weighted by its weight over its occupied cells (module doc). shape: at least
        (nq, nq), as every grid of :func:`register_source` is."""
        if shape[0] < self.nq or shape[1] < self.nq:
            raise ShapeError(f"maps: grid {shape} smaller than the source's ({self.nq}, {self.nq})")
        out = np.zeros((2, *shape), np.complex64)
        out[:, : self.nq, : self.nq] = self._small_maps(yaw)
        return out

    def _turned(self, yaw: float) -> np.ndarray:
        """(2, nq, nq) complex64: the unweighted maps (:func:`_rasterise`) of the source's
        cells turned by ``yaw`` (radians)."""
        c, s = math.cos(yaw), math.sin(yaw)
        rot = self.qxy @ np.array([[c, s], [-s, c]])  # rows: R @ x
        cells = np.floor((rot + self.radius) / self.config.cell).astype(np.int64)
        return _cell_maps(cells, self.qlab, (self.nq, self.nq), self.phases)

    def _small_maps(self, yaw: float) -> np.ndarray:
        """:meth:`maps` on the (nq, nq) grid that holds every turned cell (a larger grid
        only adds zeros), computed once per yaw and kept."""
        found = self._small.get(yaw)
        if found is not None:
            return found
        config = self.config
        q = self._turned(yaw)
        n_wall = max(int(np.count_nonzero(q[0].real)), 1)
        n_obj = max(int(np.count_nonzero(q[0].imag)), 1)
        n_lab = max(int(np.count_nonzero(q[1])), 1)
        out = np.empty_like(q)
        out[0] = (config.wall_weight / n_wall) * q[0].real + 1j * (
            config.object_weight / n_obj
        ) * q[0].imag
        out[1] = (config.label_weight / n_lab) * q[1]
        self._keep(self._small, yaw, out)
        return out

    def occupied_map(self, yaw: float) -> np.ndarray:
        """(nq, nq) float32: O_y / n_O of the module doc, the source's occupied cells
        (wall or object) turned by ``yaw`` (radians), each 1 / their count; kept."""
        found = self._occupied.get(yaw)
        if found is None:
            q = self._turned(yaw)
            occupied = (q[0].real != 0) | (q[0].imag != 0)
            found = occupied.astype(np.float32) / max(int(occupied.sum()), 1)
            self._keep(self._occupied, yaw, found)
        return found

    def occupied_spectra(self, yaws: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """(Y, H, W // 2 + 1) complex64 real 2-D spectra of :meth:`occupied_map` for
        each of ``yaws``, zero-padded to ``shape`` (kept like :meth:`spectra`)."""
        import scipy.fft as sfft

        key = (shape, np.asarray(yaws, np.float64).tobytes())
        found = self._occupied_spectra.get(key)
        if found is None:
            occupied = np.stack([self.occupied_map(float(y)) for y in yaws])
            found = sfft.rfft2(occupied, s=shape, workers=1)
            self._keep(self._occupied_spectra, key, found, _SPECTRA_KEPT)
        return found

    def spectra(self, yaws: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """(Y, 4, H, W // 2 + 1) complex64 real 2-D spectra of :meth:`maps` for each of
        ``yaws``, as four real channels (:func:`_real_channels`): the maps zero-padded
        from their (nq, nq) grid by the transform itself (the same numbers as
        transforming the padded maps)."""
        import scipy.fft as sfft

        key = (shape, np.asarray(yaws, np.float64).tobytes())
        F = self._spectra.get(key)
        if F is None:
            F = np.empty((len(yaws), 4, shape[0], shape[1] // 2 + 1), np.complex64)
            for chunk in np.array_split(np.arange(len(yaws)), max(1, len(yaws) // 12)):
                Q = np.stack([self._small_maps(float(yaws[k])) for k in chunk])
                F[chunk] = sfft.rfft2(_real_channels(Q), s=shape, workers=1)
            self._keep(self._spectra, key, F, _SPECTRA_KEPT)
        return F

    def _keep(self, cache: dict, key, value, limit: int | None = None) -> None:
        """Store ``value`` in ``cache`` under the source's lock, first evicting the oldest
        entries so that at most ``limit`` are kept (None: no limit): the matcher fills
        one source's caches from several threads, and an unguarded eviction could pop
        a key another thread has just popped. Two threads that miss the same key
        compute the same value, and the later one is kept."""
        with self._lock:
            while limit is not None and len(cache) >= limit:
                cache.pop(next(iter(cache)))
            cache[key] = value


def _real_channels(maps: np.ndarray) -> np.ndarray:
    """(..., 4, H, W) float32: the real and imaginary parts of each of the (..., 2, H, W)
    complex maps (wall, object, and the class phase's two parts): ``Re(conj(q) d)`` is
    ``Re q Re d + Im q Im d``, so the correlation of the complex maps' real part is the
    sum of the four real correlations, and each takes a real FFT (half the work of a
    complex one when transformed back)."""
    m = np.asarray(maps)
    parts = (m[..., 0, :, :].real, m[..., 0, :, :].imag, m[..., 1, :, :].real,
             m[..., 1, :, :].imag)  # fmt: skip
    return np.stack(parts, axis=-3).astype(np.float32)


# grid shapes whose source spectra are kept (a shortlist holds rooms of a few sizes)
_SPECTRA_KEPT = 8


def _useful(labels: np.ndarray) -> np.ndarray:
    """Points registration uses: walls and objects (not floor, ceiling, unlabelled)."""
    return ((labels > 0) & ~np.isin(labels, (FLOOR, CEILING))) | (labels == WALL)


def _grid_len(n: int) -> int:
    import scipy.fft as sfft

    return int(sfft.next_fast_len(-(-n // 32) * 32))


@dataclass
class _Grids:
    """What the correlation needs: the source, the target's smoothed maps and their
    spectrum on a grid both fit in."""

    source: Source
    lo: np.ndarray  # (2,) grid origin (target frame, plane coordinates)
    shape: tuple[int, int]
    D: np.ndarray  # (2, H, W) complex64 target maps, smoothed
    FD: np.ndarray  # their real 2-D spectra, four channels (4, H, W // 2 + 1)
    dz: float  # height offset target - source floors
    # what the footprint needs: the target's points, its box (cells), and a dict kept in
    # the target's memo for its cells and spectra (None: no footprint wanted)
    target_points: np.ndarray | None = None
    box: np.ndarray | None = None
    footprints: dict | None = None

    @property
    def FS(self) -> np.ndarray | None:
        """The footprint's real 2-D spectrum (H, W // 2 + 1), computed on first use and
        kept with the target; None when the source's config wants no footprint."""
        import scipy.fft as sfft

        if self.footprints is None or self.target_points is None or self.box is None:
            return None
        config = self.source.config
        close = round(config.seen_close / config.cell)
        key = (self.shape, close)
        if key not in self.footprints:
            if "cells" not in self.footprints:
                self.footprints["cells"] = footprint_cells(
                    self.target_points, self.source.B, self.lo, config.cell, self.box
                )
            F = footprint_map(self.footprints["cells"], self.box, self.shape, close)
            kept = [k for k in self.footprints if k != "cells"]
            while len(kept) >= _TARGET_GRIDS_KEPT:
                self.footprints.pop(kept.pop(0))
            self.footprints[key] = sfft.rfft2(F, workers=1)
        return self.footprints[key]


def footprint_cells(
    points: np.ndarray, frame: np.ndarray, lo: np.ndarray, cell: float, box: np.ndarray
) -> np.ndarray:
    """(K, 2) int64: the cells of side ``cell`` (origin ``lo`` (2,) in the plane of
    ``frame`` (3, 3)) that ``points`` (N, 3) fall in, those inside ``box`` (2,) cells
    only, repeats kept; non-finite points are ignored."""
    ij = np.floor((points @ frame[:2].T - lo) / cell)
    ij = ij[np.isfinite(ij).all(axis=1)].astype(np.int64)
    return ij[((ij >= 0) & (ij < box)).all(axis=1)]


def _prepare(
    source: Source, tp: np.ndarray, tl: np.ndarray, memo: dict | None = None
) -> _Grids | None:
    """The target's grids for ``source``; ``memo``: a dict kept with the target (its
    distinct cells per plane frame, and its maps and spectrum per grid shape, are
    computed once and reused by every source met later)."""
    import scipy.fft as sfft

    cell = source.config.cell
    if not source.usable:
        return None
    memo = {} if memo is None else memo
    frame = ("register", source.B.tobytes(), cell)
    if frame not in memo:
        t3 = tp @ source.B.T
        tkeep = _useful(tl)
        if not tkeep.any():
            memo[frame] = None
        else:
            txy = t3[tkeep, :2]
            lo = txy.min(axis=0) - cell
            span = txy.max(axis=0) + cell - lo
            cells = _unique_cells(np.floor((txy - lo) / cell).astype(np.int64), tl[tkeep])
            # the points stay for the footprint, whose cells are found on first use
            memo[frame] = (lo, span, cells, _floor_height(t3[:, 2], tl), {}, tp, {})
    found = memo[frame]
    if found is None:
        return None
    lo, span, (ti, tlab), floor, grids, points, footprints = found
    shape = tuple(_grid_len(math.ceil(s / cell) + source.nq + 1) for s in span)
    key = (shape, source.config.seed)
    if key not in grids:
        D = _smooth(_cell_maps(ti, tlab, shape, source.phases))
        while len(grids) >= _TARGET_GRIDS_KEPT:
            grids.pop(next(iter(grids)))
        grids[key] = (D, sfft.rfft2(_real_channels(D), workers=1))
    D, FD = grids[key]
    if not source.config.seen_hypotheses:
        return _Grids(source, lo, shape, D, FD, floor - source.floor)
    box = np.ceil(span / cell).astype(np.int64)
    return _Grids(source, lo, shape, D, FD, floor - source.floor, points, box, footprints)


def footprint_map(
    cells: np.ndarray, box: np.ndarray, shape: tuple[int, int], close: int
) -> np.ndarray:
    """F of the module doc, (H, W) float32: :func:`footprint_mask` on a grid of
    ``shape`` (which holds ``box``), smoothed like the target's maps."""
    out = np.zeros(shape, np.float32)
    out[: int(box[0]), : int(box[1])] = footprint_mask(cells, box, close)
    return _smooth(out)


# grid shapes whose target maps and spectrum (and footprint) a target keeps (queries of
# a few sizes)
_TARGET_GRIDS_KEPT = 2


def seen_scores(g: _Grids, yaws: np.ndarray) -> np.ndarray:
    """V (Y, H, W) float32 of the module doc for each of ``yaws`` (radians) over every
    circular shift, by FFT: ``V[y, k] = sum_n O_y[n] F[n + k]``, the share of the
    source's occupied cells on the target's footprint (``g`` prepared with
    ``seen_hypotheses`` > 0)."""
    import scipy.fft as sfft

    FS = g.FS
    if FS is None:
        raise ValueError("seen_scores: the grids were prepared without a footprint")
    FO = g.source.occupied_spectra(yaws, g.shape)
    out = np.empty((len(yaws), *g.shape), np.float32)
    for chunk in np.array_split(np.arange(len(yaws)), max(1, len(yaws) // 12)):
        out[chunk] = sfft.irfft2(np.conj(FO[chunk]) * FS, s=g.shape, workers=1)
    return out


def correlation_scores(g: _Grids, yaws: np.ndarray) -> np.ndarray:
    """S (Y, H, W) float32 for each of ``yaws`` (radians) over every circular shift, by
    FFT: ``S[y, k] = sum_ch sum_n Re(conj(Q_y[ch, n]) D[ch, n + k])``, as the sum of the
    four real channels' correlations (:func:`_real_channels`)."""
    import scipy.fft as sfft

    # every transform here runs on one thread (workers=1): the grids are small (about
    # 100 x 100), so a thread pool per transform costs more than it saves, and the
    # matcher already aligns its candidates on threads of its own (docs/benchmarks.md)
    FQ = g.source.spectra(yaws, g.shape)
    out = np.empty((len(yaws), *g.shape), np.float32)
    for chunk in np.array_split(np.arange(len(yaws)), max(1, len(yaws) // 12)):
        prod = (np.conj(FQ[chunk]) * g.FD).sum(axis=1)
        out[chunk] = sfft.irfft2(prod, s=g.shape, workers=1)
    return out


def register(
    source_points: np.ndarray,
    source_labels: np.ndarray,
    target_points: np.ndarray,
    target_labels: np.ndarray,
    up: np.ndarray | None = None,
    config: RegisterConfig | None = None,
) -> list[Hypothesis]:
    """Candidate 4-DoF poses (source -> target) of two labelled clouds, best first.

    source_points: (N, 3), source_labels: (N,) sunrgbd37 ids (0 unlabelled); target
    likewise (M, 3), (M,); up: (3,) gravity direction shared by both (z when None). The
    clouds may be in any frames that share ``up``. Returns up to ``config.hypotheses``
    hypotheses from S, then up to ``config.seen_hypotheses`` from S_seen (module doc);
    empty when either cloud has no wall or object points.
    To register one source against many targets, prepare it once with :class:`Source`
    and call :func:`register_source`.
    """
    return register_source(Source(source_points, source_labels, up, config),
                           target_points, target_labels)  # fmt: skip


def register_source(
    source: Source,
    target_points: np.ndarray,
    target_labels: np.ndarray,
    *,
    memo: dict | None = None,
) -> list[Hypothesis]:
    """:func:`register` of a prepared source (its up and config) against one target.
    memo: a dict kept with the target across calls (:func:`_prepare`); the hypotheses
    are the same with or without it."""
    reg = prepare_registration(source, target_points, target_labels, memo=memo)
    return [] if reg is None else reg.hypotheses() + reg.seen_hypotheses()


def prepare_registration(
    source: Source,
    target_points: np.ndarray,
    target_labels: np.ndarray,
    *,
    memo: dict | None = None,
) -> Registration | None:
    """The scores S of a prepared source against one target (:class:`Registration`),
    None when either has no wall or object points; memo as in :func:`register_source`."""
    tp = np.asarray(target_points, np.float64)
    check_shape("target_points", tp, (None, 3))
    tl = np.asarray(target_labels).ravel().astype(np.int64)
    check_shape("target_labels", tl, (len(tp),))
    g = _prepare(source, tp, tl, memo)
    if g is None:
        return None
    return Registration(g)


class Registration:
    """One source against one target: S over every yaw and shift, computed once; its
    peaks as hypotheses (:meth:`hypotheses`), and on demand the peaks of S_seen apart
    from them (:meth:`seen_hypotheses`, which computes V), so that a caller can try
    those only when the first ones do not align (module doc)."""

    def __init__(self, g: _Grids) -> None:
        self.g = g
        config = g.source.config
        self.yaws = np.radians(np.arange(0.0, 360.0, config.yaw_step))
        self.S = correlation_scores(g, self.yaws)
        self._out: list[Hypothesis] = []
        self._shifts: list[np.ndarray] = []
        _add_peaks(g, _peaks(self.S, self.yaws), config.hypotheses, self._out, self._shifts,
                   False)  # fmt: skip
        self._seen: list[Hypothesis] | None = None

    def hypotheses(self) -> list[Hypothesis]:
        """Up to ``hypotheses`` poses from the peaks of S, best first."""
        return [h for h in self._out if not h.seen]

    def seen_hypotheses(self) -> list[Hypothesis]:
        """Up to ``seen_hypotheses`` poses from the peaks of S_seen, each ``min_yaw`` or
        ``min_shift`` from every other hypothesis (none when ``seen_hypotheses`` is 0)."""
        if self._seen is None:
            config = self.g.source.config
            if config.seen_hypotheses:
                V = seen_scores(self.g, self.yaws)
                seen = self.S / np.maximum(V, np.float32(config.min_seen))
                _add_peaks(self.g, _peaks(seen, self.yaws), config.seen_hypotheses,
                           self._out, self._shifts, True)  # fmt: skip
            self._seen = [h for h in self._out if h.seen]
        return self._seen


def _peaks(S: np.ndarray, yaws: np.ndarray) -> list[tuple[float, float, int, int]]:
    """The best shift of each yaw of scores S (Y, H, W): (score, yaw, row, column), best
    first (ties in yaw order)."""
    flat = S.reshape(len(yaws), -1)
    best = flat.argmax(axis=1)
    W = S.shape[2]
    return sorted(
        ((float(flat[k, j]), float(yaws[k]), int(j) // W, int(j) % W) for k, j in enumerate(best)),
        key=lambda p: -p[0],
    )


def _add_peaks(
    g: _Grids, peaks, n: int, out: list[Hypothesis], shifts: list[np.ndarray], seen: bool
) -> None:
    """Append to ``out`` (and where each lays the source's centre to ``shifts``) the
    poses of the first ``n`` of ``peaks`` (:func:`_peaks`) at least ``min_yaw`` or
    ``min_shift`` from every hypothesis already there; ``seen``: they come from S_seen.
    The shift compared is where the source's centre lands in the target's plane, not
    the pose's translation: that one also moves with the yaw, by the source centre's
    distance from its frame's origin times the angle (0.7 m for 5 degrees at 8 m), so
    two turns of one peak would pass as distinct."""
    config = g.source.config
    src = g.source
    added = 0
    for score, yaw, kr, kc in peaks:
        if added >= n:
            break
        # circular shift -> signed translation in cells
        kr = kr - g.shape[0] if kr > g.shape[0] - src.nq - 1 else kr
        kc = kc - g.shape[1] if kc > g.shape[1] - src.nq - 1 else kc
        c, s = math.cos(yaw), math.sin(yaw)
        R2 = np.array([[c, -s], [s, c]])
        centre = g.lo + src.radius + np.array([kr, kc]) * config.cell
        t2 = centre - R2 @ src.centre
        if any(
            _yaw_gap(yaw, math.radians(h.yaw)) < math.radians(config.min_yaw)
            and np.linalg.norm(centre - t) < config.min_shift
            for h, t in zip(out, shifts)
        ):
            continue
        R3 = np.eye(3)
        R3[:2, :2] = R2
        T = np.eye(4)
        T[:3, :3] = src.B.T @ R3 @ src.B
        T[:3, 3] = src.B.T @ np.array([t2[0], t2[1], g.dz])
        out.append(Hypothesis(T, score, math.degrees(yaw), seen))
        shifts.append(centre)
        added += 1


def _yaw_gap(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)
