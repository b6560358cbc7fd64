"""The window's answer to a records database it cannot use (issue 13, "Files that are not
what they should be").

`game.app.App.start` opens the records; when `therapy.records.Records` refuses the file
(not a database, another program's, damaged or truncated, of a newer version, read-only)
the window still opens — on the title, with the refusal in the red records strip — and
`RefusalManager` runs it: every way out of the title (Start, Therapist menu, Quit) leads
to `RefusalScene`, which names the file, the problem and what can be done, and whose
buttons go back to the title or close the window. No device is opened, nothing is
recorded and the file is not touched. Closing needs no PIN here: the PIN is kept in the
database that could not be opened, and with no session and no device there is nothing
for it to guard (the window's close button closes it as well).
"""

from __future__ import annotations

from typing import Any

import pygame

from game import layout
from game.app import RECORDS_STRIP_H
from game.render import common
from game.scenes import Scene, SceneManager, Transition

#: what the therapist can do about a refused file, whatever the problem
ADVICE = ("The file was not changed. Close the program and start it with a records file "
          "it can use (--db PATH), make a read-only file writable, or restore the file "
          "from a backup.")


def split_refusal(db_path: Any, message: str) -> tuple[str, str]:
    """(the file, the problem) of a refusal message: ``RecordsError`` messages start
    with the file's path ("… is damaged …" → "the file is damaged …"); one that does not
    is all problem."""
    path = str(db_path)
    rest = message[len(path):].strip(" :") if message.startswith(path) else ""
    return path, (f"the file {rest}" if rest else message)


class RefusalScene(Scene):
    """The records file was refused: which file, why, and what to do; Back (the title)
    or Close the program."""

    name = "refusal"

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        m = layout.scaled(size, 40, 20, 60)
        bh = int(layout.clamp(h * 0.085, 44, 60))
        cw = min(620, w - 2 * m)
        r_back, r_quit = layout.row(pygame.Rect((w - cw) // 2, h - m - bh, cw, bh), 2,
                                    gap=20)
        self.button("back", "Back", r_back)
        self.button("quit", "Close the program", r_quit)
        top = RECORDS_STRIP_H + 16
        self.title_rect = pygame.Rect(m, top, w - 2 * m, 56)
        self.text_rect = pygame.Rect(m, top + 76, w - 2 * m, r_back.top - 20 - (top + 76))

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("title")
        if key == "quit":
            self.app.running = False
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        a = self.app.assets
        common.fit_text(surface, a, "The records cannot be opened", self.title_rect, 44,
                        common.BAD, anchor="center")
        path, problem = split_refusal(self.app.db_path, self.app.records_refused or "")
        r = self.text_rect
        y = r.y
        for s, size, colour in ((f"File: {path}", 30, common.INK),
                                (f"Problem: {problem}", 28, common.INK),
                                (ADVICE, 26, common.MUTED)):
            box = pygame.Rect(r.x, y, r.w, max(0, min(r.h // 3, r.bottom - y)))
            y = common.fit_text(surface, a, s, box, size, colour).bottom + 24


class RefusalManager(SceneManager):
    """The scene manager of a window whose records were refused: the title and the
    refusal screen only; any other scene asked for is the refusal screen."""

    def go(self, t: Transition) -> None:
        if t.to not in ("title", RefusalScene.name):
            t = Transition(RefusalScene.name, {"wanted": t.to})
        super().go(t)
