"""Lighting conditions and the colour camera: from albedo and normals to an 8-bit image.

A rendered frame (:class:`~semloc.sim.render.Render`) carries per-pixel albedo, room-frame
normals and hit points. :func:`shade` lights it with a :class:`Lighting`:

    irradiance = ambient * (hemisphere: 0.7 + 0.3 n_z)
               + sum over point lights  colour * I * max(0, n.l) / (1 + (d / r)^2)
               + the directional light   colour * I * max(0, n.l)
    radiance   = albedo * irradiance + emission (windows, lamps, screens)

then the camera: exposure gain, a fixed white balance (set for daylight, so warm lamp light
comes out orange), shot + read noise in linear units (so dark images are noisier once the
gain lifts them), and a tone curve (gamma, plus an S-curve for high contrast) applied by a
4096-entry lookup table. No cast shadows.

Conditions (:data:`LIGHTINGS`):

``daylight``
    bright and cool (about 6500 K): sky fill plus a broad light in front of every window
    (up to three), so brightness falls off away from the window side; windows glow.
``dim``
    one weak ceiling light in the middle of the room, little fill; the gain is raised, so
    the image is dark, flat and noisy.
``warm``
    lamps only (about 2700 K): a point light just above each lamp object (or two
    stand-in lamps near walls when the room has none) with strong falloff, almost no fill;
    lamps glow.
``directional``
    one strong directional light from a random side and height, weak fill: hard shading
    per face normal, high contrast.

Everything random (light placement, directions) is drawn from the generator passed to
:func:`make_lighting`; the noise from a :class:`~semloc.sim.sensor.NoiseBank`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import LIGHTINGS
from .render import Geometry, Render

_COOL = (0.88, 0.96, 1.10)
_WARM = (1.0, 0.66, 0.36)
_NEUTRAL = (1.0, 0.97, 0.92)


@dataclass(frozen=True)
class PointLight:
    """A point light: position (3,) room frame, colour (3,), intensity, falloff radius r
    (irradiance scales as ``1 / (1 + (d / r)^2)``)."""

    position: tuple[float, float, float]
    color: tuple[float, float, float]
    intensity: float
    radius: float


@dataclass(frozen=True)
class Lighting:
    """One lighting condition and camera setting.

    ``ambient`` (3,): hemisphere fill irradiance. ``points``: point lights.
    ``sun_direction`` (3,) unit vector *towards* the directional light (or None),
    ``sun_color`` (3,), ``sun_intensity``. ``emission``: radiance (3,) of emissive
    surfaces by kind (1 window, 2 lamp, 3 screen). ``exposure``: linear gain;
    ``gamma``; ``contrast`` in 0..1 (S-curve blend); ``read_noise`` / ``shot_noise``:
    sensor noise std in linear units before the gain (``sigma^2 = read^2 + shot * x``).
    """

    name: str
    ambient: tuple[float, float, float]
    points: tuple[PointLight, ...] = ()
    sun_direction: tuple[float, float, float] | None = None
    sun_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sun_intensity: float = 0.0
    emission: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    exposure: float = 1.0
    gamma: float = 2.2
    contrast: float = 0.0
    read_noise: float = 0.003
    shot_noise: float = 0.0004

    def to_json(self) -> dict:
        """A JSON-ready summary (recorded in scan.json under ``"sim"``)."""
        doc = {
            "name": self.name,
            "ambient": [round(v, 4) for v in self.ambient],
            "points": [
                {
                    "position": [round(v, 3) for v in p.position],
                    "color": list(p.color),
                    "intensity": round(p.intensity, 3),
                    "radius": round(p.radius, 3),
                }
                for p in self.points
            ],
            "exposure": self.exposure,
            "gamma": self.gamma,
            "contrast": self.contrast,
        }
        if self.sun_direction is not None:
            doc["sun_direction"] = [round(v, 4) for v in self.sun_direction]
            doc["sun_intensity"] = round(self.sun_intensity, 3)
        return doc


def _scale(c: tuple[float, ...], k: float) -> tuple[float, float, float]:
    return (c[0] * k, c[1] * k, c[2] * k)


def _wall_point(size: np.ndarray, rng: np.random.Generator, inset: float, z: float):
    """A point ``inset`` metres in front of a random wall, at height ``z``."""
    k = int(rng.integers(4))
    s = float(rng.uniform(0.25, 0.75))
    x, y = float(size[0]), float(size[1])
    xy = [(s * x, inset), (x - inset, s * y), (s * x, y - inset), (inset, s * y)][k]
    return (xy[0], xy[1], z)


def make_lighting(name: str, geom: Geometry, rng: np.random.Generator) -> Lighting:
    """The lighting ``name`` (one of :data:`LIGHTINGS`) for the room ``geom``."""
    size = geom.room_size
    if name == "daylight":
        windows = [m for m, n in enumerate(geom.names) if n == "window"]
        windows.sort(key=lambda m: -float(np.prod(geom.half[m][[0, 2]])))
        pts = []
        for m in windows[:3]:
            normal = geom.rot[m][:, 1]  # front of a wall item faces into the room
            p = geom.centers[m] + normal * 0.6
            pts.append(PointLight(tuple(float(v) for v in p), _COOL, 1.3, 2.2))
        if not pts:  # no window: light comes in from a doorway side anyway
            pts.append(PointLight(_wall_point(size, rng, 0.6, 1.6), _COOL, 1.1, 2.2))
        return Lighting(
            name,
            ambient=_scale(_COOL, 0.42),
            points=tuple(pts),
            emission={1: (0.95, 0.97, 1.0), 3: (0.05, 0.06, 0.08)},
            exposure=1.0,
            gamma=2.2,
            read_noise=0.002,
            shot_noise=0.0003,
        )
    if name == "dim":
        centre = (float(size[0] / 2), float(size[1] / 2), float(size[2]) - 0.3)
        return Lighting(
            name,
            ambient=_scale(_NEUTRAL, 0.06),
            points=(PointLight(centre, _NEUTRAL, 0.22, 2.0),),
            emission={1: (0.12, 0.13, 0.15), 3: (0.10, 0.12, 0.18)},
            exposure=1.3,
            gamma=2.2,
            read_noise=0.012,
            shot_noise=0.002,
        )
    if name == "warm":
        lamps = [m for m, n in enumerate(geom.names) if n == "lamp"]
        pts = []
        for m in lamps[:3]:
            top = geom.centers[m] + np.array([0.0, 0.0, geom.half[m][2] + 0.08])
            pts.append(PointLight(tuple(float(v) for v in top), _WARM, 1.4, 0.8))
        while len(pts) < 2 and not lamps:
            pts.append(PointLight(_wall_point(size, rng, 0.5, 1.2), _WARM, 1.4, 0.8))
        return Lighting(
            name,
            ambient=_scale(_WARM, 0.035),
            points=tuple(pts),
            emission={1: (0.04, 0.04, 0.05), 2: (0.9, 0.7, 0.4), 3: (0.06, 0.07, 0.1)},
            exposure=1.8,
            gamma=2.2,
            read_noise=0.008,
            shot_noise=0.0015,
        )
    if name == "directional":
        az = float(rng.uniform(0, 2 * math.pi))
        el = float(rng.uniform(math.radians(25), math.radians(60)))
        d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
        return Lighting(
            name,
            ambient=_scale(_NEUTRAL, 0.07),
            sun_direction=d,
            sun_color=(1.0, 0.97, 0.9),
            sun_intensity=1.25,
            emission={1: (0.9, 0.9, 0.88), 3: (0.03, 0.03, 0.04)},
            exposure=1.0,
            gamma=2.0,
            contrast=0.6,
            read_noise=0.003,
            shot_noise=0.0004,
        )
    raise ValueError(f"unknown lighting {name!r} (known: {', '.join(LIGHTINGS)})")


def tone_lut(lighting: Lighting, size: int = 4096) -> np.ndarray:
    """(size,) uint8: the camera's tone curve from linear 0..1 to 8-bit (gamma, S-curve)."""
    x = np.linspace(0.0, 1.0, size)
    y = x ** (1.0 / lighting.gamma)
    if lighting.contrast > 0:
        y = (1 - lighting.contrast) * y + lighting.contrast * (3 * y**2 - 2 * y**3)
    return np.clip(np.round(y * 255.0), 0, 255).astype(np.uint8)


def irradiance(frame: Render, lighting: Lighting) -> np.ndarray:
    """(H, W, 3) float32 light arriving at each pixel's surface (see module docs)."""
    n = frame.normals
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    P = frame.points
    shape = nz.shape
    # scalar irradiance per light colour, expanded to colour once at the end
    fields: dict[tuple[float, float, float], np.ndarray] = {}
    hemi = nz * np.float32(0.3)
    hemi += np.float32(0.7)
    fields[tuple(lighting.ambient)] = hemi
    lx, ly, lz, d2, ndl = (np.empty(shape, np.float32) for _ in range(5))
    for light in lighting.points:
        np.subtract(np.float32(light.position[0]), P[..., 0], out=lx)
        np.subtract(np.float32(light.position[1]), P[..., 1], out=ly)
        np.subtract(np.float32(light.position[2]), P[..., 2], out=lz)
        np.multiply(nx, lx, out=ndl)
        ndl += ny * ly
        ndl += nz * lz
        np.maximum(ndl, 0, out=ndl)
        np.multiply(lx, lx, out=d2)
        d2 += ly * ly
        d2 += lz * lz
        # n.l / |l| * I / (1 + d^2 / r^2)
        lx[...] = d2
        lx += np.float32(1e-6)
        np.sqrt(lx, out=lx)
        d2 *= np.float32(1 / light.radius**2)
        d2 += np.float32(1.0)
        lx *= d2
        ndl /= lx
        ndl *= np.float32(light.intensity)
        _accumulate(fields, light.color, ndl)
    if lighting.sun_direction is not None:
        sd = lighting.sun_direction
        np.multiply(nx, np.float32(sd[0]), out=ndl)
        ndl += ny * np.float32(sd[1])
        ndl += nz * np.float32(sd[2])
        np.maximum(ndl, 0, out=ndl)
        ndl *= np.float32(lighting.sun_intensity)
        _accumulate(fields, lighting.sun_color, ndl)
    E = np.zeros((*shape, 3), np.float32)
    for color, f in fields.items():
        for c in range(3):
            E[..., c] += f * np.float32(color[c])
    return E


def _accumulate(fields: dict, color: tuple[float, ...], value: np.ndarray) -> None:
    key = tuple(color)
    if key in fields:
        fields[key] += value
    else:
        fields[key] = value.copy()


def shade(
    frame: Render,
    lighting: Lighting,
    noise: np.ndarray | None = None,
    lut: np.ndarray | None = None,
) -> np.ndarray:
    """The 8-bit colour image (H, W, 3) uint8 of ``frame`` under ``lighting``.

    ``noise``: (H, W, 3) float32 standard normal samples (e.g. from
    :meth:`~semloc.sim.sensor.NoiseBank.normal`), or None for a noise-free image.
    ``lut``: the tone curve from :func:`tone_lut` (computed when None).
    """
    rad = irradiance(frame, lighting)
    rad *= frame.albedo
    if lighting.emission and frame.emissive.any():
        table = np.zeros((4, 3), np.float32)
        for kind, c in lighting.emission.items():
            table[kind] = c
        glow = frame.emissive > 0
        em = table[frame.emissive[glow].astype(np.intp)]
        rad[glow] = rad[glow] * 0.3 + em * (0.7 + 0.3 * frame.albedo[glow])
    if lut is None:
        lut = tone_lut(lighting)
    top = len(lut) - 1
    g = lighting.exposure
    # y = lut index = top * gain * radiance; its noise: var = (top g read)^2 + top g shot y
    rad *= np.float32(top * g)
    if noise is not None:
        sigma = rad * np.float32(top * g * lighting.shot_noise)
        sigma += np.float32((top * g * lighting.read_noise) ** 2)
        np.sqrt(sigma, out=sigma)
        sigma *= noise
        rad += sigma
    np.clip(rad, 0, top, out=rad)
    return np.take(lut, rad.astype(np.int16))
