"""From the device's task space to a task's 2-D scene and from the scene to the screen.

`PlaneMap` maps the patient's workspace box onto a task's scene rectangle [scene m]
through one of three planes (which device axes become the scene's horizontal, vertical and
depth axes): `frontal` (x → right, z → up, depth y: shelves, eggs), `top` (x → right,
y → up the screen, depth z: stove, arm washing) and `side` (y → right, z → up, depth x:
eating). The map is per-axis affine, so the whole scene is reachable in any calibrated
workspace. `ScreenView` fits the scene into a surface, uniform scale, centred, y up.
Pure maths; nothing here draws.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from therapy.workspace import Workspace

#: plane name → (device axis shown horizontally, vertically, as depth)
PLANES: dict[str, tuple[int, int, int]] = {
    "frontal": (0, 2, 1),
    "top": (0, 1, 2),
    "side": (1, 2, 0),
}


@dataclass(frozen=True)
class PlaneMap:
    """Workspace box ↔ scene rectangle [0, W] × [0, H] scene metres plus depth 0..1."""

    plane: str
    workspace: Workspace
    scene_size_m: tuple[float, float]

    def __post_init__(self) -> None:
        if self.plane not in PLANES:
            raise ValueError(f"unknown plane {self.plane!r}; valid planes: {', '.join(PLANES)}")
        w, h = self.scene_size_m
        if not (w > 0 and h > 0):
            raise ValueError(f"scene_size_m must be positive, got {self.scene_size_m}")

    @property
    def axes(self) -> tuple[int, int, int]:
        return PLANES[self.plane]

    def to_scene(self, p: np.ndarray) -> tuple[float, float, float]:
        """(scene x, scene y [scene m], depth 0..1) of the device point p [m]."""
        u = self.workspace.to_unit(p)
        a, b, d = self.axes
        w, h = self.scene_size_m
        return float(u[a] * w), float(u[b] * h), float(u[d])

    def to_device(self, sx: float, sy: float, depth: float = 0.5) -> np.ndarray:
        """The device point [m] at scene (sx, sy) and depth 0..1."""
        a, b, d = self.axes
        w, h = self.scene_size_m
        u = np.empty(3)
        u[a], u[b], u[d] = sx / w, sy / h, depth
        return self.workspace.from_unit(u)

    def scene_gain(self) -> tuple[float, float]:
        """Scene metres per device metre along the scene's x and y."""
        a, b, _ = self.axes
        size = self.workspace.size
        w, h = self.scene_size_m
        return float(w / size[a]), float(h / size[b])

    def scene_velocity(self, v: np.ndarray) -> tuple[float, float]:
        """Scene velocity [scene m/s] of a device velocity v [m/s]."""
        a, b, _ = self.axes
        gx, gy = self.scene_gain()
        return float(v[a] * gx), float(v[b] * gy)

    def device_length(self, scene_length_m: float) -> float:
        """A scene length as device metres (mean of the two in-plane gains)."""
        gx, gy = self.scene_gain()
        return float(scene_length_m / (0.5 * (gx + gy)))


@dataclass(frozen=True)
class ScreenView:
    """Scene [0, W] × [0, H] (y up) fitted into a pixel rectangle (y down)."""

    scene_size_m: tuple[float, float]
    rect: tuple[int, int, int, int]  # x, y, width, height [px]

    # scale and origin are cached: a frame maps ~300 points (arm washing), and the
    # view is frozen, so they cannot change after construction.
    @cached_property
    def scale(self) -> float:
        """Pixels per scene metre."""
        w, h = self.scene_size_m
        return min(self.rect[2] / w, self.rect[3] / h)

    @cached_property
    def origin(self) -> tuple[float, float]:
        """Pixel position of scene (0, 0), the bottom-left corner."""
        w, h = self.scene_size_m
        s = self.scale
        x0 = self.rect[0] + 0.5 * (self.rect[2] - w * s)
        y0 = self.rect[1] + 0.5 * (self.rect[3] + h * s)
        return x0, y0

    def px(self, sx: float, sy: float) -> tuple[int, int]:
        """Pixel of the scene point (sx, sy) [m]."""
        x0, y0 = self.origin
        s = self.scale
        return int(round(x0 + sx * s)), int(round(y0 - sy * s))

    def length(self, scene_m: float) -> int:
        return max(1, int(round(scene_m * self.scale)))

    def scene(self, px: float, py: float) -> tuple[float, float]:
        """Scene point under the pixel (px, py)."""
        x0, y0 = self.origin
        s = self.scale
        return (px - x0) / s, (y0 - py) / s
