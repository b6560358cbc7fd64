"""The progress report on screen: the RGB image `therapy.reports.report_image` draws
(matplotlib, off-screen) as a pygame surface, and a helper that fits it into a rectangle.
Rendering only reads state: nothing here queries the records or changes the image.
"""

from __future__ import annotations

import numpy as np
import pygame


def report_surface(rgb: np.ndarray) -> pygame.Surface:
    """A new surface (w × h, 24-bit RGB) holding a copy of the image `rgb` (uint8, shape
    (h, w, 3), as `report_image` returns it). Anything else is a `ValueError`."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3 or 0 in a.shape:
        raise ValueError(f"report image must be uint8 of shape (h, w, 3), got {a.dtype} "
                         f"{a.shape}")
    h, w = a.shape[:2]
    # frombuffer would share the array's memory; copy it so the surface owns its pixels
    return pygame.image.frombuffer(np.ascontiguousarray(a).tobytes(), (w, h), "RGB").copy()


def blit_fitted(surface: pygame.Surface, image: pygame.Surface, rect: pygame.Rect
                ) -> pygame.Rect:
    """Draw `image` centred in `rect`, scaled down (aspect kept, smooth) if it is larger;
    returns where it went. A surface made for the current size blits unscaled."""
    iw, ih = image.get_size()
    s = min(1.0, rect.width / iw, rect.height / ih)
    if s < 1.0:
        image = pygame.transform.smoothscale(image, (max(1, int(iw * s)), max(1, int(ih * s))))
    r = image.get_rect(center=rect.center)
    surface.blit(image, r)
    return r
