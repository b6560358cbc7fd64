"""The report image as a pygame surface: size, pixels copied (not shared), bad arrays
refused, and a real report image drawn on the window's surface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygame
import pytest

from game.render.report_view import blit_fitted, report_surface


@pytest.fixture(autouse=True)
def _pygame():
    pygame.init()
    yield
    pygame.quit()


def test_surface_has_the_image_pixels() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(37, 53, 3), dtype=np.uint8)
    surf = report_surface(rgb)
    assert surf.get_size() == (53, 37)
    assert np.array_equal(pygame.surfarray.array3d(surf).swapaxes(0, 1), rgb)
    rgb[:] = 0  # the surface owns a copy
    assert pygame.surfarray.array3d(surf).std() > 0


def test_non_contiguous_views_are_fine() -> None:
    rgb = np.zeros((40, 60, 3), np.uint8)
    rgb[:, :, 0] = np.arange(60, dtype=np.uint8)
    view = rgb[::2, ::3]  # (20, 20, 3), strided
    surf = report_surface(view)
    assert np.array_equal(pygame.surfarray.array3d(surf).swapaxes(0, 1), view)


@pytest.mark.parametrize("bad", [np.zeros((4, 4, 3), np.float64), np.zeros((4, 4), np.uint8),
                                 np.zeros((4, 4, 4), np.uint8), np.zeros((0, 4, 3), np.uint8)])
def test_bad_arrays_are_refused(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"uint8 of shape \(h, w, 3\)"):
        report_surface(bad)


def test_blit_fitted_scales_down_only() -> None:
    screen = pygame.Surface((400, 300))
    big = report_surface(np.full((600, 800, 3), 200, np.uint8))
    r = blit_fitted(screen, big, pygame.Rect(0, 0, 400, 300))
    assert r.size == (400, 300)
    small = report_surface(np.full((50, 100, 3), 10, np.uint8))
    r = blit_fitted(screen, small, pygame.Rect(0, 0, 400, 300))
    assert r.size == (100, 50) and r.center == (200, 150)
    assert tuple(screen.get_at((200, 150)))[:3] == (10, 10, 10)


def test_a_report_image_on_the_window(tmp_path: Path) -> None:
    from game.session import run_headless_session
    from therapy.reports import report_image

    db = tmp_path / "r.sqlite3"
    run_headless_session("shelves", "rehab3d", "moderate", "off", 5.0, seed=0, db_path=db,
                         record_as="p1")
    rgb = report_image(db, "p1", (1240, 530))
    surf = report_surface(rgb)
    screen = pygame.Surface((1280, 720))
    screen.fill((238, 242, 246))
    blit_fitted(screen, surf, pygame.Rect(20, 100, 1240, 530))
    shot = pygame.surfarray.array3d(screen).swapaxes(0, 1)
    assert np.array_equal(shot[100:630, 20:1260], rgb)
