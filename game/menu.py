"""The therapist's side of the window (issue 5, "Therapist menu"): the PIN gate, patient
management, per-task settings, session plans, workspace calibration, reports, and handing
a patient's session over to the patient's side.

Every scene here except the PIN scene is `therapist_only`: the `SceneManager` sends any
transition into one to the PIN scene while the menu is locked, so the patient's side can
never reach settings or other patients. The first start asks to create the credential
(`therapy.auth`: at least 6 characters, stored only as an scrypt record in the records
database) and shows the one-time recovery code once; afterwards the PIN is checked
through the app's `PinGate` (5 failures lock it, 30 s doubling to 15 min; the count and
the lock are kept in the records database, so a restart keeps them), and "Forgot PIN?"
takes the recovery code through the same lockout to set a new PIN. The typed PIN (and
recovery code) lives only in the entry widget and is cleared right after it was checked;
it is never logged or stored.

Values are typed into pygame_gui entries and drop-downs, read when the therapist saves,
and validated by `therapy.settings` / `therapy.records`; an invalid value is refused
with its valid range shown on screen and nothing is saved. Scenes keep their values in
their own state, so a resize (which rebuilds the widgets) loses nothing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pygame
import pygame_gui
from pygame_gui.elements import UIDropDownMenu, UISelectionList, UITextEntryLine

from device.servo import frame_ticks
from game import layout
from game.hold import HoldKey
from game.labels import END_NAMES, MODE_NAMES, RESIST_NAMES, ROBOT_NAMES, display
from game.plain_results import duration_words
from game.render import common
from game.render.trial_table import draw_trial_table, totals_words
from game.scenes import (
    MOUSE_INTENT_SPEED_M_S,
    RECORDS_TOP,
    Scene,
    Transition,
    draw_keys,
    follow,
)
from game.tasks import TITLES
from game.tasks.base import FRAME_S
from therapy.auth import (
    MAX_FAILURES,
    InvalidCredentialRecord,
    PinPolicyError,
    RecoveryCodeFormatError,
    check_pin_policy,
    hash_pin,
    hash_recovery_code,
    needs_setup,
    new_recovery_code,
    normalise_recovery_code,
)
from therapy.records import AFFECTED_SIDES, RecordsError
from therapy.settings import (
    CHOICES,
    LABELS,
    NUMBER_RANGES,
    TASK_NAMES,
    SettingError,
    TaskSettings,
    check_plan,
    default_plan,
    settings_from_dict,
)


class FormScene(Scene):
    """A scene with text entries and drop-downs; `values` survive a re-layout.

    Drop-downs list identifiers and show their display names (`game.labels`); `values`
    and what is saved hold the identifier. A refused value is shown at its field:
    `refuse(key, message)` keeps the message in `error` and the field in `error_field`,
    and the scene's drawing frames that field's widget in red and writes the message in
    the field's slot (`slots[key]`: the free space beside or below the widget that
    `layout` reserved for it). Messages that concern no field, and successes, go to the
    status line (`status_rect`). Layouts are computed from the window size with
    `game.layout`; the text areas they reserve are in `areas`."""

    therapist_only = True
    #: the red frame around a refused field: its distance from the widget and width [px]
    FRAME_GAP = 2
    FRAME_W = 3

    def __init__(self, app: Any) -> None:
        super().__init__(app)
        self.entries: dict[str, UITextEntryLine] = {}
        self.drops: dict[str, UIDropDownMenu] = {}
        self.values: dict[str, str] = {}
        self.hidden: set[str] = set()
        self.slots: dict[str, pygame.Rect] = {}
        self.slot_align: dict[str, str] = {}
        self.areas: dict[str, pygame.Rect] = {}
        self.status_rect: pygame.Rect | None = None
        self.message = ""
        self.error = ""
        self.error_field: str | None = None
        self.ls = 26

    def enter(self, payload: dict[str, Any]) -> None:
        self.message = payload.get("message", "")
        self.error = ""
        self.error_field = None
        super().enter(payload)

    def layout(self, size: tuple[int, int]) -> None:
        self.read()  # what was typed before the widgets are rebuilt
        super().layout(size)
        self.entries, self.drops = {}, {}
        self.slots, self.areas, self.slot_align = {}, {}, {}
        w, h = size
        self.status_rect = pygame.Rect(40, h - 40, max(0, w - 80), 30)
        #: the size of the form's labels [px], grown with the window
        self.ls = layout.scaled(size, 26, 22, 34)

    def load_values(self, values: dict[str, str]) -> None:
        """Replace the form's values (another record was loaded). The widgets showing the
        old values are forgotten, so the next `layout` cannot read them back over these."""
        self.entries, self.drops = {}, {}
        self.values = dict(values)

    def refuse(self, key: str | None, message: str) -> None:
        """Show `message` at the field `key` (None: on the status line)."""
        self.error, self.error_field, self.message = message, key, ""

    def succeed(self, message: str) -> None:
        self.error, self.error_field, self.message = "", None, message

    def entry(self, key: str, rect: pygame.Rect, hidden: bool = False) -> UITextEntryLine:
        e = UITextEntryLine(rect, self.app.ui)
        if hidden:
            e.set_text_hidden(True)
            self.hidden.add(key)
        else:
            e.set_text(str(self.values.get(key, "")))
        self.entries[key] = e
        return e

    def dropdown(self, key: str, options: tuple[str, ...], rect: pygame.Rect,
                 names: dict[str, str] | None = None) -> None:
        """A drop-down of the identifiers `options`, showing their names in `names`
        (`game.labels.display`; None: the identifiers are the words shown)."""
        shown = [(o if names is None else display(names, o), o) for o in options]
        current = self.values.get(key, options[0])
        start = next((s for s in shown if s[1] == current), shown[0])
        self.drops[key] = UIDropDownMenu(shown, start, rect, self.app.ui)

    def read(self) -> dict[str, str]:
        """The widgets' current values into `values` (hidden entries are not kept; a
        drop-down gives its option's identifier, not the name it shows)."""
        for k, e in self.entries.items():
            if e.alive() and k not in self.hidden:
                self.values[k] = e.get_text()
        for k, d in self.drops.items():
            if d.alive():
                opt = d.selected_option
                self.values[k] = opt[1] if isinstance(opt, tuple) else str(opt)
        return self.values

    # -- measuring and drawing text ------------------------------------------------------
    def font(self, size: int) -> pygame.font.Font:
        return common.font(self.app.assets, size)

    def text_w(self, s: str, size: int) -> int:
        return self.font(size).size(s)[0]

    def line_h(self, size: int) -> int:
        return layout.line_height(self.font(size))

    def text_in(self, surface: pygame.Surface, s: str, rect: pygame.Rect, size: int = 26,
                colour: tuple[int, int, int] = common.MUTED, min_size: int = 16,
                align: str = "left") -> None:
        """`s` inside `rect`: wrapped onto the lines that fit, the font shrunk from `size`
        down to `min_size` until it does (and cut with '…' past that); `align` "left",
        "center" or "right"."""
        if not s or rect.w <= 0:
            return
        sizes = [*range(size, min_size, -2), min_size] if size > min_size else [size]
        sz, lines, lh = layout.fit_block(s, rect.w, rect.h, sizes, self.font)
        for i, ln in enumerate(lines):
            y = rect.y + i * lh
            pos, anchor = {"left": ((rect.x, y), "topleft"),
                           "center": ((rect.centerx, y), "midtop"),
                           "right": ((rect.right, y), "topright")}[align]
            common.text(surface, self.app.assets, ln, pos, sz, colour, anchor=anchor)

    def titled_page(self, size: tuple[int, int], title: tuple[int, int, int], gap: int,
                    bottom: float = 0.5) -> tuple[pygame.Rect, pygame.Rect]:
        """The page's area inside margins scaled from the window (`bottom` × the margin
        below), its title's line taken from the top into `areas["title"]` at a font of
        `title` = (nominal, smallest, largest) px scaled from the window, and `gap` px
        under it. Returns (page, the rest below the title)."""
        w, h = size
        m = layout.scaled(size, 40, 20, 60)
        area = pygame.Rect(m, RECORDS_TOP + 8, w - 2 * m, h - RECORDS_TOP - 8 - int(m * bottom))
        self.title_size = layout.scaled(size, *title)
        self.areas["title"], rest = layout.take(area, "top", self.line_h(self.title_size),
                                                gap=gap)
        return area, rest

    def label(self, surface: pygame.Surface, s: str, pos: tuple[int, int], size: int = 26,
              colour: tuple[int, int, int] = common.MUTED) -> None:
        common.text(surface, self.app.assets, s, pos, size, colour)

    def widget_rect(self, key: str) -> pygame.Rect | None:
        w = self.entries.get(key) or self.drops.get(key)
        return None if w is None or not w.alive() else w.rect

    def mark_field(self, surface: pygame.Surface, key: str, message: str) -> None:
        """The field `key` framed in red and `message` in its slot."""
        r = self.widget_rect(key)
        if r is not None:
            d = 2 * (self.FRAME_GAP + self.FRAME_W)
            pygame.draw.rect(surface, common.BAD, r.inflate(d, d), self.FRAME_W,
                             border_radius=6)
        slot = self.slots.get(key)
        if slot is not None:
            self.text_in(surface, message, slot, 22, common.BAD,
                         align=self.slot_align.get(key, "left"))

    def draw_field_error(self, surface: pygame.Surface) -> None:
        """The refused field framed in red, its message in its slot."""
        if self.error and self.error_field is not None:
            self.mark_field(surface, self.error_field, self.error)

    def draw_status(self, surface: pygame.Surface) -> None:
        """The status line (an error that concerns no field, or a success), and a refused
        field's frame and message."""
        r = self.status_rect or pygame.Rect(40, surface.get_height() - 40,
                                            surface.get_width() - 80, 30)
        if self.error and (self.error_field is None or self.error_field not in self.slots):
            self.text_in(surface, self.error, r, 26, common.BAD)
        elif self.message and not self.error:
            self.text_in(surface, self.message, r, 26, common.GOOD)
        self.draw_field_error(surface)


# -- the PIN gate ---------------------------------------------------------------------------
def lock_words(seconds: float) -> str:
    """A lock's remaining time as shown: whole seconds rounded up (never "0 s" while
    locked), minutes and seconds from one minute on."""
    s = max(1, math.ceil(seconds - 1e-9))
    if s < 60:
        return f"{s} s"
    m, s = divmod(s, 60)
    return f"{m} min {s} s" if s else f"{m} min"


class PinScene(FormScene):
    """Create the therapist credential (first start) or enter it: to open the menu (or
    the scene the payload's ``after`` names), or, with ``{"after": "quit"}``, to quit the
    program (a correct PIN ends the app's loop; the menu stays locked).

    Its modes (`mode`; the scene stays "pin" throughout):

    - "setup" (first start): the new PIN twice and the one-time recovery code
      (`therapy.auth.new_recovery_code`), shown on this screen only; "Written down —
      create PIN" stores the PIN's and the code's scrypt records together;
    - "enter": the PIN through the app's gate (its count and lock live in the records,
      so a restart keeps them), and "Forgot PIN?";
    - "recover": the recovery code, through the same gate (a wrong code is a failure);
    - "newpin": after an accepted code, a new PIN twice and a NEW recovery code; storing
      them replaces both records at once, so the used code never works again;
    - "newcode": after a right PIN on a database set up before recovery codes existed
      (schema version 4 or older), a first recovery code, shown once; "Not now" goes
      on without one and the next login shows a new one.

    Where a code is shown, Enter in an entry does not confirm: only the button does.
    """

    name = "pin"
    therapist_only = False
    #: the modes that show a recovery code (and need the "written down" button)
    CODE_MODES = ("setup", "newpin", "newcode")

    def __init__(self, app: Any) -> None:
        super().__init__(app)
        self.mode = "enter"
        #: the recovery code on screen (code modes only; never stored in clear)
        self.code: str | None = None
        #: the recovery record the accepted code matched ("newpin" only)
        self.used_recovery: str | None = None

    @property
    def setup(self) -> bool:
        return self.mode == "setup"

    def enter(self, payload: dict[str, Any]) -> None:
        self.after = payload.get("after", "therapist")
        self.after_payload = dict(payload.get("after_payload", {}))
        self.used_recovery = None
        try:
            first_start = needs_setup(self.app.records.get_credential())
        except InvalidCredentialRecord as e:  # shown by the app; never a new set-up
            raise RecordsError(f"the stored therapist credential is damaged ({e}); the "
                               f"menu cannot be opened") from None
        if first_start:
            self.mode, self.code = "setup", new_recovery_code()
        else:
            self.mode, self.code = "enter", None
            self.app.pin_gate().refresh()  # a lock kept in the records shows at once
        super().enter(payload)

    def exit(self) -> dict[str, Any]:
        self._clear()
        self.mode, self.code, self.used_recovery = "enter", None, None
        return super().exit()

    @property
    def quitting(self) -> bool:
        return self.after == "quit"

    def title(self) -> str:
        if self.mode in ("setup", "enter"):
            if self.quitting:
                return "Quit — therapist PIN"
            return "Create the therapist PIN" if self.setup else "Therapist menu"
        return {"recover": "Forgot PIN: recovery code", "newpin": "Set a new PIN",
                "newcode": "Your recovery code"}[self.mode]

    def intro(self) -> str:
        return {
            "setup": "First start: choose a PIN or password of at least 6 characters. "
                     "Write down the recovery code: it is shown only now, and sets a new "
                     "PIN once if this one is forgotten.",
            "recover": "Type the recovery code written down when the PIN was set. A "
                       "wrong code counts like a wrong PIN towards the lock.",
            "newpin": "Code accepted. Choose a new PIN, and write down this NEW recovery "
                      "code: the old one stops working when the new PIN is set.",
            "newcode": "This installation has no recovery code yet. Write this one down: "
                       "it is shown only now, and sets a new PIN once if the PIN is "
                       "forgotten.",
        }.get(self.mode, "")

    def fields(self) -> list[tuple[str, str]]:
        return {"setup": [("pin", "New PIN"), ("repeat", "Repeat it")],
                "enter": [("pin", "PIN or password")],
                "recover": [("code", "Recovery code (16 letters and digits)")],
                "newpin": [("pin", "New PIN"), ("repeat", "Repeat it")],
                "newcode": []}[self.mode]

    def labels(self) -> tuple[str, str]:
        """The texts of the ok and back buttons."""
        quit_ = self.quitting
        return {"setup": ("Written down — create & quit" if quit_ else
                          "Written down — create PIN", "Back"),
                "enter": ("Quit" if quit_ else "Unlock", "Back"),
                "recover": ("Use the code", "Back"),
                "newpin": ("Written down — set PIN", "Cancel"),
                "newcode": ("Written down — go on", "Not now")}[self.mode]

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        m = layout.scaled(size, 40, 20, 60)
        area = pygame.Rect(m, RECORDS_TOP + 8, w - 2 * m, h - RECORDS_TOP - 8 - m)
        cw = min(520, area.w)
        x = (w - cw) // 2
        self.title_size = layout.scaled(size, 56, 38, 64)
        self.code_size = layout.scaled(size, 52, 40, 64)
        eh = layout.clamp(h * 0.075, 40, 54)
        bh = layout.clamp(h * 0.085, 44, 60)
        fields = self.fields()
        lh, slot_h = self.line_h(self.ls) + 6, 2 * self.line_h(22) + 6
        code_h = self.line_h(self.code_size) + 24 if self.mode in self.CODE_MODES else 0
        title_h = self.line_h(self.title_size) + 16
        forgot_h = bh + 12 if self.mode == "enter" else 0
        rest = title_h + code_h + len(fields) * (lh + eh + slot_h) + 10 + bh + forgot_h
        # the intro at its own size where there is room (else `text_in` shrinks it)
        f = self.font(self.ls - 2)
        n = len(layout.wrap(self.intro(), cw, lambda t: f.size(t)[0])) if self.intro() else 0
        intro_lh = self.line_h(self.ls - 2)
        while n > 2 and rest + n * intro_lh + 10 + 2 * self.line_h(24) > area.h:
            n -= 1
        intro_h = n * intro_lh + 10 if n else 0
        total = rest + intro_h
        y = area.y + max(0, (area.h - total) // 3)
        self.areas["title"] = pygame.Rect(area.x, y, area.w, title_h - 16)
        y += title_h
        if intro_h:
            self.areas["intro"] = pygame.Rect(x, y, cw, intro_h - 10)
            y += intro_h
        if code_h:
            self.areas["code"] = pygame.Rect(x, y, cw, code_h - 12)
            y += code_h
        self.field_labels = []
        for key, text in fields:
            self.field_labels.append((text, pygame.Rect(x, y, cw, lh - 6)))
            self.entry(key, pygame.Rect(x, y + lh, cw, eh), hidden=True)
            self.slots[key] = pygame.Rect(x, y + lh + eh + 6, cw, slot_h - 6)
            y += lh + eh + slot_h
        ok, back = self.labels()
        back_w = layout.clamp(cw * 0.3, 120, 170)
        r_ok = pygame.Rect(x, y + 10, cw - back_w - 20, bh)
        r_back = pygame.Rect(r_ok.right + 20, y + 10, back_w, bh)
        self.button("ok", ok, r_ok)
        self.button("back", back, r_back)
        below = r_ok.bottom
        if self.mode == "enter":
            r_forgot = pygame.Rect(x, r_ok.bottom + 12, cw, bh)
            self.button("forgot", "Forgot PIN? Use the recovery code", r_forgot)
            below = r_forgot.bottom
        self.status_rect = pygame.Rect(x, below + 12, cw,
                                       max(0, min(2 * self.line_h(24), area.bottom
                                                  - below - 12)))
        if fields:
            self.entries[fields[0][0]].focus()

    def _clear(self) -> None:
        for e in self.entries.values():
            e.set_text("")

    def _switch(self, mode: str, code: str | None = None) -> None:
        """Another mode of the scene (its widgets rebuilt; anything typed cleared)."""
        self._clear()
        self.mode, self.code = mode, code
        self.error, self.error_field, self.message = "", None, ""
        self.layout(self.app.size)

    def _proceed(self, message: str = "") -> Transition | None:
        """The credential was accepted (or just created): quit, or open what was asked."""
        self.code, self.used_recovery = None, None
        if self.quitting:  # the program ends; the menu stays locked
            self.app.running = False
            return None
        self.app.unlocked = True
        payload = dict(self.after_payload)
        if message:
            payload["message"] = message
        return Transition(self.after, payload)

    def _new_pin(self) -> str | None:
        """The new PIN typed twice (the entries cleared), or None after refusing it."""
        pin, repeat = self.entries["pin"].get_text(), self.entries["repeat"].get_text()
        self._clear()
        try:
            check_pin_policy(pin)
        except PinPolicyError as e:
            self.refuse("pin", f"Refused: {e}.")
            return None
        if pin != repeat:
            self.refuse("repeat", "The two entries differ; type the same PIN twice.")
            return None
        return pin

    def _wrong(self, what: str, gate: Any) -> None:
        key = "code" if self.mode == "recover" else "pin"
        wait = gate.locked_for_s()
        self.refuse(key, f"Wrong {what}. Locked for {lock_words(wait)}." if wait > 0 else
                    f"Wrong {what} ({gate.failures} of {MAX_FAILURES} before the menu "
                    f"locks).")

    def submit(self) -> Transition | None:
        records = self.app.records
        if self.mode == "setup":
            pin = self._new_pin()
            if pin is None:
                return None
            records.set_credential(hash_pin(pin), hash_recovery_code(self.code))
            self.app.gate = None  # the next gate is made for the new record
            return self._proceed()
        if self.mode == "newpin":
            pin = self._new_pin()
            if pin is None:
                return None
            try:
                records.replace_credential_after_recovery(
                    hash_pin(pin), hash_recovery_code(self.code), self.used_recovery)
            except ValueError as e:  # the code was used meanwhile (another window)
                self._switch("enter")
                self.refuse(None, f"Not changed: {e}.")
                return None
            self.app.gate = None
            return self._proceed("New PIN set; the old recovery code no longer works.")
        if self.mode == "newcode":
            records.set_recovery(hash_recovery_code(self.code))
            return self._proceed()
        gate = self.app.pin_gate()
        if self.mode == "recover":
            typed = self.entries["code"].get_text()
            self._clear()
            try:
                normalise_recovery_code(typed)
            except RecoveryCodeFormatError as e:  # cannot be a code: not a guess
                self.refuse("code", f"Refused: {e}.")
                return None
            recovery = records.get_recovery()
            if recovery is None:
                self.refuse("code", "No recovery code was set up on this installation: "
                            "see the README, \"Forgotten PIN\".")
                return None
            if gate.locked_for_s() > 0:
                self.refuse("code", f"Locked: try again in {lock_words(gate.locked_for_s())}.")
                return None
            try:
                accepted = gate.attempt_recovery(typed, recovery)  # counted, and saved
            except InvalidCredentialRecord:
                self.refuse("code", "The stored recovery code is damaged and cannot be "
                            "checked: see the README, \"Forgotten PIN\".")
                return None
            if not accepted:
                self._wrong("recovery code", gate)
                return None
            self._switch("newpin", new_recovery_code())
            self.used_recovery = recovery
            return None
        pin = self.entries["pin"].get_text()
        self._clear()
        if gate.locked_for_s() > 0:
            self.refuse("pin", f"Locked: try again in {lock_words(gate.locked_for_s())}.")
            return None
        if not gate.attempt(pin):  # the count is in the records before this is shown
            self._wrong("PIN", gate)
            return None
        if not self.quitting and records.get_recovery() is None:
            self._switch("newcode", new_recovery_code())
            return None
        return self._proceed()

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            if self.mode in ("recover", "newpin"):
                self._switch("enter")
                return None
            if self.mode == "newcode":  # the PIN was right: on, without a code for now
                return self._proceed()
            self._clear()
            return Transition("title")
        if key == "forgot":
            self._switch("recover")
            return None
        if key == "ok":
            return self.submit()
        if event.type == pygame_gui.UI_TEXT_ENTRY_FINISHED \
                and event.ui_element in self.entries.values():
            if self.mode not in self.CODE_MODES:
                return self.submit()
            # where a code is shown only the "written down" button confirms
            if event.ui_element is self.entries.get("pin") and "repeat" in self.entries:
                self.entries["repeat"].focus()
            else:
                self.succeed(f"Press \"{self.labels()[0]}\" once the recovery code is "
                             f"written down.")
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        self.text_in(surface, self.title(), self.areas["title"], self.title_size, common.INK,
                     min_size=28, align="center")
        if "intro" in self.areas:
            self.text_in(surface, self.intro(), self.areas["intro"], self.ls - 2,
                         min_size=16)
        if "code" in self.areas and self.code is not None:
            r = self.areas["code"]
            pygame.draw.rect(surface, common.PANEL, r, border_radius=8)
            pygame.draw.rect(surface, common.ACCENT, r, 3, border_radius=8)
            self.text_in(surface, self.code, r.inflate(-16, -(r.h - self.line_h(
                self.code_size))), self.code_size, common.INK, min_size=24, align="center")
        for text, r in self.field_labels:
            self.text_in(surface, text, r, self.ls)
        gate = self.app.gate
        if self.mode in ("enter", "recover") and gate is not None \
                and gate.locked_for_s() > 0:
            # the countdown, drawn only, at the entry
            key = "code" if self.mode == "recover" else "pin"
            self.mark_field(surface, key,
                            f"Locked: try again in {lock_words(gate.locked_for_s())}.")
            return
        self.draw_status(surface)


# -- the therapist's home ---------------------------------------------------------------------
class TherapistScene(FormScene):
    """Patients (select, create, edit, archive) and what to do for the selected one."""

    name = "therapist"
    #: the selected patient's actions, in reading order (down the first column)
    ACTIONS = (("start", "Start session"), ("edit", "Edit patient"),
               ("settings", "Task settings"), ("plan", "Session plan"),
               ("calibrate", "Calibrate workspace"), ("assess", "Spasticity test"),
               ("report", "Progress report"), ("results", "Session results"),
               ("archive", "Archive / restore"))

    def enter(self, payload: dict[str, Any]) -> None:
        self.show_archived = bool(payload.get("show_archived", False))
        self.selected: str | None = payload.get("patient_id", self.app.active_patient)
        super().enter(payload)

    def patients(self) -> list[dict[str, Any]]:
        return self.app.records.list_patients(include_archived=self.show_archived)

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        area, rest = self.titled_page(size, (52, 36, 64), 12,
                                      bottom=0.5)
        self.areas["footer"], rest = layout.take(rest, "bottom", self.line_h(self.ls - 4),
                                                 gap=6)
        self.status_rect, rest = layout.take(rest, "bottom", self.line_h(26), gap=10)
        bh = layout.clamp(h * 0.075, 40, 60)
        gap = 16
        left, right = layout.take(rest, "left", layout.clamp(rest.w * 0.42, 240, 560),
                                  gap=layout.clamp(rest.w * 0.05, 24, 80))
        lab_h = self.line_h(self.ls) + 8
        # the patients: their list, and New patient / Show archived under it
        self.areas["patients"], left = layout.take(left, "top", lab_h)
        below, left = layout.take(left, "bottom", bh, gap=12)
        items = [(self._item(p), p["id"]) for p in self.patients()]
        ids = [i for _, i in items]
        if self.selected not in ids:
            self.selected = ids[0] if ids else None
        start = next((it for it in items if it[1] == self.selected), None)
        self.list = UISelectionList(left, items, self.app.ui, default_selection=start)
        r_new, r_arch = layout.row(below, 2, gap=gap)
        self.button("new", "New patient", r_new)
        self.button("archived", "Hide archived" if self.show_archived else "Show archived",
                    r_arch)
        # the selected patient's actions; free play and the lock below them
        self.areas["selected"], right = layout.take(right, "top", lab_h)
        bottom, right = layout.take(right, "bottom", bh, gap=20)
        for cols in (2, 1, 3, 4):
            try:
                cells = layout.grid(right, len(self.ACTIONS), cols, gap=(gap, 12),
                                    min_size=(170, 40), max_size=(320, 60), order="columns")
                break
            except layout.LayoutError:
                continue
        else:  # smaller than the window's minimum size: as large as there is room for
            cells = layout.grid(right, len(self.ACTIONS), 2, gap=(8, 8), order="columns")
        for (k, t), r in zip(self.ACTIONS, cells, strict=True):
            self.button(k, t, r)
        r_free, r_lock = layout.row(bottom, 2, gap=gap, max_w=cells[0].w)
        self.button("free", "Free play / demo", r_free)
        self.button("lock", "Lock menu", r_lock)

    @staticmethod
    def _item(p: dict[str, Any]) -> str:
        name = p["display_name"] or "(no name)"
        return f"{p['id']} · {name}" + ("  [archived]" if p["archived"] else "")

    def handle(self, event: pygame.event.Event) -> Transition | None:
        if event.type == pygame_gui.UI_SELECTION_LIST_NEW_SELECTION and \
                event.ui_element is self.list:
            sel = self.list.get_single_selection(include_object_id=True)
            self.selected = sel[1] if isinstance(sel, tuple) else sel
            return None
        key = self.pressed(event)
        if key == "lock" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            self.app.unlocked = False
            return Transition("title")
        if key == "new":
            return Transition("patient_edit", {"patient_id": None})
        if key == "free":
            return Transition("patient")
        if key == "archived":
            self.show_archived = not self.show_archived
            self.layout(self.app.size)
            return None
        if key is None:
            return None
        if self.selected is None:
            self.refuse(None, "Create or select a patient first.")
            return None
        pid = self.selected
        if key == "archive":
            archived = self.app.records.get_patient(pid)["archived"]
            self.app.records.archive_patient(pid, not archived)
            self.succeed(f"{pid} restored." if archived else f"{pid} archived (records kept).")
            if self.app.active_patient == pid and not archived:
                self.app.active_patient = None
            self.layout(self.app.size)
            return None
        if key == "start":
            if self.app.records.get_patient(pid)["archived"]:
                self.refuse(None, f"{pid} is archived; restore the patient first.")
                return None
            self.app.active_patient = pid
            self.app.unlocked = False  # the patient's side takes over, the menu locks
            return Transition("title")
        to = {"edit": "patient_edit", "settings": "settings", "plan": "plan",
              "calibrate": "calibration", "assess": "assessment", "report": "report",
              "results": "session_results"}[key]
        return Transition(to, {"patient_id": pid})

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        self.text_in(surface, "Therapist menu", self.areas["title"], self.title_size,
                     common.INK, min_size=28)
        self.text_in(surface, "Patients", self.areas["patients"], self.ls)
        self.text_in(surface, f"selected: {self.selected or 'none'}", self.areas["selected"],
                     self.ls)
        foot = self.areas["footer"]
        where = (f"patient side: {self.app.active_patient or 'no patient'} · records "
                 f"{self.app.db_path}")
        common.text(surface, self.app.assets,
                    layout.elide(where, foot.w, lambda t: self.text_w(t, self.ls - 4),
                                 middle=True), foot.topleft, self.ls - 4, common.MUTED)
        self.draw_status(surface)


class PatientEditScene(FormScene):
    """Create a patient (pseudonymous id, display name, affected side, notes) or edit one.
    A refused id or name is shown under its entry (`therapy.records` says why)."""

    name = "patient_edit"
    ID_HINT = "letters, digits, '-' or '_'; no real names in the id"
    LABELS = {"id": "Pseudonymous id", "display_name": "Display name",
              "affected_side": "Affected side", "notes": "Notes"}

    def enter(self, payload: dict[str, Any]) -> None:
        self.pid = payload.get("patient_id")
        if self.pid is None:
            self.values = {"id": "", "display_name": "", "affected_side": "unknown",
                           "notes": ""}
        else:
            p = self.app.records.get_patient(self.pid)
            self.values = {k: str(p[k]) for k in ("id", "display_name", "affected_side",
                                                  "notes")}
        super().enter(payload)

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        area, rest = self.titled_page(size, (52, 36, 64), layout.scaled(size, 40, 16, 60),
                                      bottom=1.0)
        keys = ["display_name", "affected_side", "notes"]
        if self.pid is None:
            keys.insert(0, "id")
        lab_w = max(self.text_w(self.LABELS[k], self.ls) for k in keys) + 24
        x = rest.x + lab_w
        eh = layout.clamp(h * 0.07, 38, 52)
        slot_h = 2 * self.line_h(20) + 4
        self.field_labels = []
        y = rest.y
        for k in keys:
            wide = min(rest.right - x, layout.scaled(size, 760, 600, 1000) if k == "notes"
                       else layout.scaled(size, 460, 420, 640))
            r = pygame.Rect(x, y, wide, eh)
            lh = self.line_h(self.ls)
            self.field_labels.append((self.LABELS[k], pygame.Rect(rest.x, y + (eh - lh) // 2,
                                                                  lab_w - 16, lh)))
            if k == "affected_side":
                self.dropdown(k, AFFECTED_SIDES, r)
            else:
                self.entry(k, r)
            y = r.bottom + layout.clamp(h * 0.02, 12, 24)
            if k in ("id", "display_name"):  # the hint or a refusal goes under it
                self.slots[k] = pygame.Rect(x, r.bottom + 6, rest.right - x, slot_h)
                y += slot_h + 6
        bh = layout.clamp(h * 0.085, 44, 60)
        r_save, r_cancel = layout.row(pygame.Rect(x, y + 6, min(440, rest.right - x), bh), 2,
                                      gap=20)
        self.button("save", "Save", r_save)
        self.button("cancel", "Cancel", r_cancel)
        self.status_rect = pygame.Rect(x, r_save.bottom + 12, rest.right - x,
                                       max(0, min(2 * self.line_h(24),
                                                  area.bottom - r_save.bottom - 12)))

    @staticmethod
    def field_of(message: str) -> str | None:
        """The field a refusal of `therapy.records` concerns (None: none in particular)."""
        for k, words in (("id", "patient id"), ("display_name", "display name"),
                         ("affected_side", "affected side"), ("notes", "notes")):
            if words in message:
                return k
        return None

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "cancel" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("therapist", {"patient_id": self.pid})
        if key != "save":
            return None
        v = self.read()
        recs = self.app.records
        try:
            if self.pid is None:
                p = recs.add_patient(v["id"].strip(), v["display_name"].strip(),
                                     v["affected_side"], v["notes"].strip())
            else:
                p = recs.update_patient(self.pid, display_name=v["display_name"].strip(),
                                        affected_side=v["affected_side"],
                                        notes=v["notes"].strip())
        except ValueError as e:
            field = self.field_of(str(e))
            self.refuse(field if field in self.slots else None, f"Not saved: {e}.")
            return None
        return Transition("therapist", {"patient_id": p["id"], "message": f"{p['id']} saved."})

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        title = "New patient" if self.pid is None else f"Edit patient {self.pid}"
        self.text_in(surface, title, self.areas["title"], self.title_size, common.INK,
                     min_size=28)
        for text, r in self.field_labels:
            self.text_in(surface, text, r, self.ls)
        if "id" in self.slots and self.error_field != "id":
            self.text_in(surface, self.ID_HINT, self.slots["id"], 22)
        self.draw_status(surface)


# -- per-task settings --------------------------------------------------------------------
#: the settings shown, in order: (key, shown always) — gains only matter for their strategy
SETTING_ROWS: tuple[str, ...] = (
    "level", "strategy", "arm_support_pct", "force_limit_n", "duration_s", "robot",
    "resist_kind", "assist_n_per_m", "assist_max_force_n", "resist_damping_ns_per_m",
    "resist_elastic_n_per_m", "resist_weight_kg", "channel_n_per_m", "passive_hold_n")


class SettingsScene(FormScene):
    """One patient's settings for one task; saved only when every value is valid.

    The settings are a grid of cells (label and valid range over the entry or
    drop-down), in as few columns as the window's size allows; a refused value's message
    is written in a band right under its row, and its field is framed in red."""

    name = "settings"
    #: the display names of the drop-downs' identifiers
    NAMES: dict[str, dict[str, str]] = {"task": TITLES, "strategy": MODE_NAMES,
                                        "robot": ROBOT_NAMES, "resist_kind": RESIST_NAMES}

    def enter(self, payload: dict[str, Any]) -> None:
        self.pid = payload["patient_id"]
        self.task = payload.get("task", TASK_NAMES[0])
        problem = self._load()
        super().enter(payload)
        if problem:
            self.refuse(None, problem)

    def _load(self) -> str:
        """This task's stored settings (or the defaults) into the form; a stored record
        that no longer validates is replaced by the defaults and the returned message
        says so ("" otherwise)."""
        stored = self.app.records.get_settings(self.pid, self.task)
        problem = ""
        try:
            s = settings_from_dict(self.task, stored)
        except SettingError as e:  # a stored record that no longer validates
            problem = f"Stored settings were invalid ({e}); showing the defaults."
            s = TaskSettings(self.task)
        d = s.to_dict()
        self.load_values({"task": self.task, **{k: self._fmt(d[k]) for k in SETTING_ROWS}})
        return problem

    @staticmethod
    def _fmt(v: Any) -> str:
        return f"{v:g}" if isinstance(v, float) else str(v)

    def gui_text_w(self, s: str) -> int:
        """The width of `s` in the font pygame_gui draws buttons and drop-downs with."""
        return self.app.ui.get_theme().get_font(["button"]).size(s)[0]

    def _drop_w(self, key: str, options: tuple[str, ...]) -> int:
        """The narrowest drop-down that shows every option's name whole (its frame and
        arrow button take 26 px, the option button's own frame and padding 10)."""
        return max(self.gui_text_w(display(self.NAMES[key], o)) for o in options) + 40

    def _cells(self, area: pygame.Rect, eh: int, gap: tuple[int, int],
               sizes: list[int]) -> tuple[int, int, int]:
        """(columns, label font size, cell width): three columns if they fit `area` (else
        two, else four), at the largest label size at which the cells show every label,
        range and choice whole."""
        n = len(SETTING_ROWS)
        drop = max(self._drop_w(k, CHOICES[k]) for k in SETTING_ROWS if k in CHOICES)
        for cols in (3, 2, 4):
            rows = -(-n // cols)
            cell_w = (area.w - (cols - 1) * gap[0]) // cols
            for ls in sizes:
                need = max(self.text_w(LABELS[k], ls) + 12 + (
                    self.text_w(NUMBER_RANGES[k].describe(), ls - 4) if k in NUMBER_RANGES
                    else 0) for k in SETTING_ROWS)
                cell_h = self.line_h(ls) + 4 + eh
                if max(need, drop, 120) <= cell_w and rows * cell_h + (rows - 1) * gap[1] \
                        <= area.h:
                    return cols, ls, min(cell_w, 420)
        return 4, sizes[-1], (area.w - 3 * gap[0]) // 4

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        area, rest = self.titled_page(size, (48, 34, 60), layout.scaled(size, 20, 10, 30),
                                      bottom=0.5)
        eh = layout.clamp(h * 0.055, 32, 44)
        task_row, rest = layout.take(rest, "top", eh, gap=layout.scaled(size, 24, 12, 36))
        lab_w = self.text_w("Task", 26) + 24
        self.areas["task"] = pygame.Rect(task_row.x, task_row.y + (eh - self.line_h(26)) // 2,
                                         lab_w - 8, self.line_h(26))
        self.dropdown("task", TASK_NAMES, pygame.Rect(
            task_row.x + lab_w, task_row.y, min(task_row.w - lab_w,
                                                max(240, self._drop_w("task", TASK_NAMES))),
            eh), TITLES)
        bh = layout.clamp(h * 0.075, 40, 60)
        bottom, rest = layout.take(rest, "bottom", bh, gap=layout.scaled(size, 16, 10, 24))
        r_save, r_back = layout.row(pygame.Rect(bottom.x, bottom.y, min(440, bottom.w), bh),
                                    2, gap=20)
        self.button("save", "Save", r_save)
        self.button("back", "Back", r_back)
        self.status_rect = pygame.Rect(r_back.right + 24, bottom.y,
                                       max(0, bottom.right - r_back.right - 24), bh)
        # the settings' cells, and room for a refusal's band under one row
        band_h = 2 * self.line_h(20) + 6
        grid = pygame.Rect(rest.x, rest.y, rest.w, max(0, rest.h - band_h - 8))
        gap = (layout.clamp(w * 0.025, 16, 48), layout.clamp(h * 0.02, 10, 20))
        sizes = list(range(layout.scaled(size, 24, 20, 30), 17, -2))
        cols, ls, cell_w = self._cells(grid, eh, gap, sizes)
        rows = -(-len(SETTING_ROWS) // cols)
        self.label_size = ls
        cell_h = self.line_h(ls) + 4 + eh
        err = (SETTING_ROWS.index(self.error_field) % rows
               if self.error and self.error_field in SETTING_ROWS else None)
        self.cells: list[tuple[str, pygame.Rect]] = []
        for i, k in enumerate(SETTING_ROWS):
            r, c = i % rows, i // rows
            x = grid.x + c * (cell_w + gap[0])
            y = grid.y + r * (cell_h + gap[1]) + (band_h + 8 if err is not None and r > err
                                                   else 0)
            self.cells.append((k, pygame.Rect(x, y, cell_w, self.line_h(ls))))
            wr = pygame.Rect(x, y + self.line_h(ls) + 4, cell_w, eh)
            if k in CHOICES:
                self.dropdown(k, CHOICES[k], wr, self.NAMES.get(k))
            else:
                self.entry(k, wr)
            if k == self.error_field:  # the band under the row, from the field or up to it
                right_side = c > 0 and grid.right - x < 420
                sx = grid.x if right_side else x
                self.slots[k] = pygame.Rect(sx, wr.bottom + 8, (wr.right if right_side else
                                                              grid.right) - sx, band_h - 2)
                self.slot_align[k] = "right" if right_side else "left"

    def handle(self, event: pygame.event.Event) -> Transition | None:
        if event.type == pygame_gui.UI_DROP_DOWN_MENU_CHANGED and \
                event.ui_element is self.drops.get("task"):
            opt = event.ui_element.selected_option
            self.task = opt[1] if isinstance(opt, tuple) else str(opt)
            self.succeed("")
            problem = self._load()  # the new task's values; the old widgets are dropped
            self.layout(self.app.size)
            if problem:
                self.refuse(None, problem)
            return None
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("therapist", {"patient_id": self.pid})
        if key == "save":
            self.save()
        return None

    def save(self) -> bool:
        v = self.read()
        s = TaskSettings(self.task)
        had_field_error = self.error_field is not None
        for k in SETTING_ROWS:
            try:
                s = s.with_value(k, v[k])
            except SettingError as e:
                self.refuse(k, f"Not saved: {e}.")
                self.layout(self.app.size)  # the message's band under the field's row
                return False
        self.app.records.set_settings(self.pid, self.task, s.to_dict())
        self.succeed(f"Saved the {TITLES[self.task]} settings of {self.pid}.")
        if had_field_error:
            self.layout(self.app.size)
        return True

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        self.text_in(surface, f"Task settings · {self.pid}", self.areas["title"],
                     self.title_size, common.INK, min_size=26)
        self.text_in(surface, "Task", self.areas["task"], 26)
        ls = self.label_size
        for k, r in self.cells:
            colour = common.BAD if k == self.error_field and self.error else common.INK
            rng = NUMBER_RANGES.get(k)
            hint_w = 0 if rng is None else self.text_w(rng.describe(), ls - 4) + 12
            self.text_in(surface, LABELS[k], pygame.Rect(r.x, r.y, r.w - hint_w, r.h), ls,
                         colour)
            if rng is not None:
                self.text_in(surface, rng.describe(), pygame.Rect(
                    r.right - hint_w, r.y + 2, hint_w, r.h - 2), ls - 4, align="right")
        self.draw_status(surface)


# -- session plans ------------------------------------------------------------------------
class PlanScene(FormScene):
    """A patient's session plan: a sequence of tasks with durations."""

    name = "plan"

    def enter(self, payload: dict[str, Any]) -> None:
        self.pid = payload["patient_id"]
        stored = self.app.records.get_plan(self.pid)
        self.plan: list[dict[str, Any]] = list(stored) if stored else default_plan()
        self.values = {"task": TASK_NAMES[0], "duration_s": "120"}
        super().enter(payload)

    def gui_text_w(self, s: str) -> int:
        return self.app.ui.get_theme().get_font(["button"]).size(s)[0]

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        area, rest = self.titled_page(size, (48, 34, 60), layout.scaled(size, 24, 12, 36),
                                      bottom=0.5)
        eh = layout.clamp(h * 0.06, 36, 48)
        lab_h = self.line_h(self.ls - 2) + 4
        self.length_label = f"length, {NUMBER_RANGES['duration_s'].describe()}"
        widths = [max(200, max(self.gui_text_w(t) for t in TITLES.values()) + 44),
                  max(140, self.text_w(self.length_label, self.ls - 2) + 8)]
        widths += [max(100, self.gui_text_w(t) + 40) for t in ("Add", "Remove last",
                                                             "Clear")]
        widths[3] = max(widths[3], 150)
        ctl = layout.flow(pygame.Rect(rest.x, rest.y + lab_h, rest.w, rest.h), widths, h=eh,
                          gap=12, row_gap=12)
        r_task, r_dur, r_add, r_remove, r_clear = ctl
        self.areas["task"] = pygame.Rect(r_task.x, rest.y, r_task.w, lab_h - 4)
        self.areas["duration"] = pygame.Rect(r_dur.x, rest.y, rest.right - r_dur.x
                                             if r_add.y > r_dur.y else r_dur.w, lab_h - 4)
        self.dropdown("task", TASK_NAMES, r_task, TITLES)
        self.entry("duration_s", r_dur)
        self.button("add", "Add", r_add)
        self.button("remove", "Remove last", r_remove)
        self.button("clear", "Clear", r_clear)
        slot_h = 2 * self.line_h(20) + 4
        below = max(r.bottom for r in ctl) + 8
        self.slots["duration_s"] = pygame.Rect(r_dur.x, below, rest.right - r_dur.x, slot_h)
        bh = layout.clamp(h * 0.075, 40, 60)
        bottom, _ = layout.take(rest, "bottom", bh)
        r_save, r_back = layout.row(pygame.Rect(bottom.x, bottom.y, min(440, bottom.w), bh),
                                    2, gap=20)
        self.button("save", "Save plan", r_save)
        self.button("back", "Back", r_back)
        self.status_rect = pygame.Rect(r_back.right + 24, bottom.y,
                                       max(0, bottom.right - r_back.right - 24), bh)
        top = below + slot_h + 8
        self.plan_size = layout.scaled(size, 28, 24, 36)
        self.areas["list"] = pygame.Rect(rest.x + 20, top, rest.w - 20,
                                         max(0, bottom.y - 12 - top))

    def plan_lines(self) -> list[tuple[str, pygame.Rect, int, tuple[int, int, int]]]:
        """(text, rect, font size, colour) of the plan's lines and its total, in one or
        two columns of the list area."""
        area = self.areas["list"]
        texts = [(f"{i + 1}.  {TITLES[it['task']]}  ·  {duration_words(it['duration_s'])}",
                  common.INK) for i, it in enumerate(self.plan)]
        total = sum(float(it["duration_s"]) for it in self.plan)
        texts.append((f"{len(self.plan)} tasks, {duration_words(total)} in all",
                      common.MUTED))
        n = len(texts)
        cols = 1 if n * self.line_h(20) <= area.h else 2
        per = -(-n // cols)
        size = next((s for s in range(self.plan_size, 19, -2)
                     if per * (self.line_h(s) + 6) <= area.h), 20)
        lh = self.line_h(size) + 6
        cw = area.w // cols
        return [(t, pygame.Rect(area.x + (i // per) * cw, area.y + (i % per) * lh, cw - 16,
                                lh - 6), size, c) for i, (t, c) in enumerate(texts)]

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("therapist", {"patient_id": self.pid})
        v = self.read()
        if key == "add":
            try:
                self.plan = check_plan([*self.plan, {"task": v["task"],
                                                     "duration_s": v["duration_s"]}])
            except SettingError as e:
                self.refuse("duration_s" if "session length" in str(e) else None,
                            f"Not added: {e}.")
                return None
            self.succeed("")
        elif key == "remove" and self.plan:
            self.plan.pop()
        elif key == "clear":
            self.plan = []
        elif key == "save":
            try:
                plan = check_plan(self.plan)
            except SettingError as e:
                self.refuse(None, f"Not saved: {e}.")
                return None
            self.app.records.set_plan(self.pid, plan)
            self.succeed(f"Saved the plan of {self.pid}: {len(plan)} tasks.")
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        self.text_in(surface, f"Session plan · {self.pid}", self.areas["title"],
                     self.title_size, common.INK, min_size=26)
        self.text_in(surface, "task", self.areas["task"], self.ls - 2)
        self.text_in(surface, self.length_label, self.areas["duration"], self.ls - 2)
        for text, r, size, colour in self.plan_lines():
            self.text_in(surface, text, r, size, colour, min_size=size)
        self.draw_status(surface)


# -- workspace calibration and the grip test ----------------------------------------------
class CalibrationScene(FormScene):
    """The ArmeoSpring workspace protocol on the device, then the grip-strength test
    (`therapy.grip_test`: three maximal squeezes of the handle, the best counts): prompt,
    progress, result.

    It opens on a choice: the patient moves the robot (the hand is the mouse here: x =
    lateral; y = height for up/down, depth for forward/back; the left button held is the
    squeeze, its force set with the wheel) or a virtual patient the therapist watches (a
    demonstration; its result is stored like any other), or the grip test alone. The
    robot compensates the device's and the arm's weight and keeps the hand in the robot's
    nominal box. During the protocol the controls are keys (a click never operates the
    robot): Space or E stops, R resets (still braked), G held 1 s resumes, Esc cancels.
    A stop pauses the protocol; the step (or grip try) it interrupted is discarded and
    repeated after the resume, so nothing done while braked counts. The workspace is
    saved as soon as its six steps are done; the grip test follows, and the therapist can
    skip it ("Skip grip test"; "Back" leaves without it too). The grip test is stored
    with the calibration's session (`Records.add_grip_test`)."""

    name = "calibration"
    WHO = ("mouse", "mild", "moderate", "severe")
    #: the mouse's squeeze: wheel step and default [N] (at most the sensor's full scale)
    MOUSE_GRIP_STEP_N = 10.0
    MOUSE_GRIP_DEFAULT_N = 100.0
    #: the protocols (None: `therapy`'s standard ones; tests set shorter ones)
    WORKSPACE_PROTOCOL: Any = None
    GRIP_PROTOCOL: Any = None

    def enter(self, payload: dict[str, Any]) -> None:
        self.pid = payload["patient_id"]
        self.robot_name = payload.get("robot", self.app.robot)
        self.driver: Any = None
        self.cal: Any = None
        self.grip: Any = None
        self.grip_saved: dict[str, Any] | None = None
        self.grip_skipped = False
        self.grip_only = False
        self.vp: Any = None
        self.hand: Any = None
        self.saved: dict[str, Any] | None = None
        self.frame_k = 0
        self.interrupted = 0
        self._was_stopped = False
        self.mouse_grip_n = self.MOUSE_GRIP_DEFAULT_N
        self.resume_key = HoldKey(pygame.K_g)
        super().enter(payload)
        if payload.get("patient") is not None:
            self.start(str(payload["patient"]), grip_only=bool(payload.get("grip_only")))

    @property
    def stage(self) -> str:
        """"choice", "workspace", "grip" or "done"."""
        if self.driver is None and self.saved is None and self.grip_saved is None:
            return "choice"
        if self.cal is not None and not self.cal.done:
            return "workspace"
        if self.grip is not None and not self.grip.done and not self.grip_skipped \
                and self.driver is not None:
            return "grip"
        return "done"

    def start(self, who: str, grip_only: bool = False) -> None:
        """Open the device and begin the protocol with `who` ("mouse" or a preset); with
        `grip_only` the grip test alone."""
        from device.fields import BoxWall, GravityCompensation
        from therapy.calibration import CalibrationProtocol, Calibrator
        from therapy.virtual_patient import PRESETS, VirtualPatient
        from therapy.workspace import default_workspace

        self.driver = self.app.open_driver(self.robot_name)
        robot = self.driver.robot
        self.ws = default_workspace(robot)
        self.hand = self.driver.read()
        self.intent = np.array(self.hand.position, dtype=float)
        self.grip_only = grip_only
        self.cal = None if grip_only else Calibrator(
            self.WORKSPACE_PROTOCOL or CalibrationProtocol(),
            origin=np.array(self.hand.position))
        self.vp = None if who == "mouse" else VirtualPatient(
            PRESETS[who], self.ws, np.random.default_rng(self.app.seed),
            grip_full_scale_n=self.full_scale_n)
        self.field = (GravityCompensation(device=1.0, arm=1.0)
                      + BoxWall(self.ws.lower, self.ws.upper, 600.0, 1.0))
        self.driver.set_field(self.field)
        self.who = who
        if grip_only:
            self._start_grip()
        self.layout(self.app.size)

    @property
    def full_scale_n(self) -> float:
        """The grip sensor's full scale [N]: the device's own where the driver tells it
        (the lockstep simulator), else our handles' 200 N."""
        from therapy.grip_test import GRIP_FULL_SCALE_N

        backend = getattr(self.driver, "backend", None)
        return float(getattr(backend, "grip_full_scale_n", GRIP_FULL_SCALE_N))

    def _start_grip(self) -> None:
        from therapy.grip_test import GripProtocol, GripTest

        self.grip = GripTest(self.GRIP_PROTOCOL or GripProtocol(), self.full_scale_n)
        self._was_stopped = False

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        stage = self.stage
        if stage == "choice":
            n = len(self.WHO) + 2
            bh = max(40, min(64, (h - RECORDS_TOP - 170) // n - 10))
            bw = min(600, w - 80)
            rects = [pygame.Rect((w - bw) // 2, RECORDS_TOP + 150 + i * (bh + 10), bw, bh)
                     for i in range(n)]
            self.button("who:mouse", "Start: the patient moves the robot", rects[0])
            for r, name in zip(rects[1:], self.WHO[1:], strict=False):
                self.button(f"who:{name}", f"Demonstration: virtual patient ({name})", r)
            self.button("grip_only", "Grip test only: the patient squeezes", rects[-2])
            self.button("end", "Back", rects[-1])
        elif stage == "grip":  # above the keys' footer
            bw, y = min(260, (w - 60) // 2), h - common.FOOTER_H - 70
            self.button("skip_grip", "Skip grip test", pygame.Rect(w - 2 * bw - 40, y, bw, 60))
            self.button("end", "Back", pygame.Rect(w - bw - 20, y, bw, 60))
        elif stage == "done" or self.saved is not None:
            self.button("end", "Back", pygame.Rect(w - 250, h - 80, 230, 60))

    @property
    def stopped(self) -> bool:
        return self.hand is not None and (self.hand.status != "ok" or self.hand.holding)

    def mouse_input(self) -> Any:
        from device.backend import HumanInput

        w, h = self.app.size
        if self.stage == "grip":  # the hand stays where it is; the button squeezes
            self.intent = np.array(self.hand.position, dtype=float)
            grip = self.mouse_grip_n if pygame.mouse.get_pressed()[0] else 0.0
            return HumanInput(target=self.intent, stiffness_n_per_m=150.0,
                              damping_ns_per_m=12.0, max_force_n=40.0,
                              grip=min(1.0, grip / self.full_scale_n))
        mx, my = pygame.mouse.get_pos()
        u, v = mx / max(1, w) - 0.5, 0.5 - my / max(1, h)
        target = self.ws.centre.copy()
        target[0] += u * 1.2 * self.ws.size[0]
        axis = 1 if self.cal.direction in ("forward", "back") else 2
        target[axis] += v * 1.2 * self.ws.size[axis]
        if self.stopped:
            self.intent = np.array(self.hand.position, dtype=float)
        else:
            self.intent = follow(self.intent, target, MOUSE_INTENT_SPEED_M_S * FRAME_S)
        return HumanInput(target=self.intent, stiffness_n_per_m=150.0, damping_ns_per_m=12.0,
                          max_force_n=40.0)

    def step_frame(self) -> None:
        from therapy.calibration import direction_vector, goal_for
        from therapy.grip_test import grip_goal

        stage = self.stage
        if stage not in ("workspace", "grip"):
            return
        if self.vp is not None:
            if stage == "workspace":
                d = self.cal.direction
                axis = int(np.argmax(np.abs(direction_vector(d))))
                goal = goal_for(d, self.ws, 0.5 * self.ws.size[axis])
            else:
                goal = grip_goal(self.grip, self.vp.rest_m)
            self.driver.set_human(self.vp.act(self.hand, goal))
        else:
            self.driver.set_human(self.mouse_input())
        self.driver.keepalive()
        step = getattr(self.driver, "step", None)
        self.hand = (step(frame_ticks(self.frame_k)) if step is not None
                     else self.driver.read())
        self.frame_k += 1
        if self.stopped:
            if not self._was_stopped:  # the step or try in progress is void: repeated
                if stage == "workspace":
                    self.cal.restart_step()
                else:
                    self.grip.restart_try()
                self.interrupted += 1
            self._was_stopped = True
            return
        self._was_stopped = False
        if stage == "workspace":
            self.cal.update(self.hand.t, np.array(self.hand.position), np.array(self.hand.q))
            if self.cal.done:
                self._save()
                if self.saved.get("session_id") is not None:
                    self._start_grip()
                self.layout(self.app.size)
        else:
            self.grip.update(self.hand.t, self.hand.grip_force_n)
            if self.grip.done:
                self._save_grip()

    def _save(self) -> None:
        from game.recorder import DB_ERRORS
        from therapy.calibration import save_calibration

        result = self.cal.result()
        robot = self.driver.robot
        try:
            sid, cid = save_calibration(self.app.records, self.pid, result, self.robot_name,
                                        list(robot.joint_names))
        except DB_ERRORS as e:
            self.error = f"Calibration NOT saved: {type(e).__name__}: {e}"
            self.saved = {"session_id": None}
            self.layout(self.app.size)
            return
        self.saved = {"session_id": sid, "calibration_id": cid,
                      "volume_l": result.volume_m3 * 1e3,
                      "box_cm": (result.box.size * 100).tolist()}
        self.message = (f"Saved: reachable volume {result.volume_m3 * 1e3:.1f} L, box "
                        + " × ".join(f"{v:.0f}" for v in self.saved["box_cm"]) + " cm.")
        self.layout(self.app.size)

    def _save_grip(self) -> None:
        from game.recorder import DB_ERRORS
        from therapy.grip_test import save_grip_test

        result = self.grip.result()
        try:
            sid = None if self.saved is None else self.saved.get("session_id")
            if sid is None:  # the grip test alone: its own calibration session
                sid = self.app.records.start_session(self.pid, self.robot_name,
                                                     "calibration", {"grip_test": True})
                self.app.records.end_session(sid)
            gid = save_grip_test(self.app.records, self.pid, result, self.robot_name, sid)
        except DB_ERRORS as e:
            self.error = f"Grip test NOT saved: {type(e).__name__}: {e}"
            self.grip_saved = {"grip_test_id": None}
            self.layout(self.app.size)
            return
        self.grip_saved = {"grip_test_id": gid, "session_id": sid,
                           "best_n": result.best_n, "at_full_scale": result.at_full_scale}
        words = f"Grip test saved: {result.words()}."
        self.message = f"{self.message} {words}".strip()
        self.layout(self.app.size)

    def update(self, dt: float) -> Transition | None:
        if not self.stopped:
            self.resume_key.cancel()
        elif self.resume_key.update(dt):
            self.driver.reset()
            self.driver.set_field(self.field)  # a new field releases the brake
        self.step_frame()
        return None

    def exit(self) -> dict[str, Any]:
        if self.driver is not None:
            self.driver.close()
            self.driver = None
        return {}

    def _leave_message(self) -> str:
        if self.saved is None and self.grip_saved is None:
            return "Calibration cancelled; nothing saved."
        if self.grip_saved is None and not self.grip_only:
            return f"{self.message} Grip test not done.".strip()
        return self.message

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key is not None and key.startswith("who:"):
            self.start(key.split(":", 1)[1])
            return None
        if key == "grip_only":
            self.start("mouse", grip_only=True)
            return None
        if key == "skip_grip":
            self.grip_skipped = True
            self.message = f"{self.message} Grip test skipped.".strip()
            self.layout(self.app.size)
            return None
        if event.type == pygame.MOUSEWHEEL and self.stage == "grip":
            self.mouse_grip_n = min(self.full_scale_n, max(
                self.MOUSE_GRIP_STEP_N, self.mouse_grip_n + self.MOUSE_GRIP_STEP_N * event.y))
            return None
        if self.driver is not None and self.resume_key.handle(event):
            return None
        if event.type == pygame.KEYDOWN:
            if event.key in (pygame.K_SPACE, pygame.K_e) and self.driver is not None:
                self.driver.estop()
            elif event.key == pygame.K_r and self.driver is not None:
                self.driver.reset()
            elif event.key == pygame.K_ESCAPE:
                key = "end"
        if key == "end":
            return Transition("therapist", {"patient_id": self.pid,
                                            "message": self._leave_message()})
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        w, h = surface.get_size()
        a = self.app.assets
        stage = self.stage
        title = "Grip test" if self.grip_only else "Workspace calibration"
        common.fit_text(surface, a, f"{title} · {self.pid}",
                        pygame.Rect(40, RECORDS_TOP + 6, w - 80, 56), 48)
        if stage == "choice":
            common.fit_text(surface, a, "Who moves the robot? The patient moves as far as "
                            "possible right, left, up, down, forward and back, holding each "
                            "for 3 s; then squeezes the handle as hard as possible 3 times "
                            "(the grip test, which can be skipped).",
                            pygame.Rect(40, RECORDS_TOP + 70, w - 80, 76), 26, common.MUTED)
            self.draw_status(surface)
            return
        if self.cal is None or stage == "grip" or (
                stage == "done" and self.grip is not None and not self.grip_skipped):
            self._draw_grip(surface)
        else:
            self._draw_workspace(surface)
        if stage in ("workspace", "grip"):
            draw_keys(surface, a, "Space: STOP  ·  R: reset  ·  hold G 1 s: resume  ·  "
                      "Esc: cancel", self.resume_key.progress)
        words = common.device_banner(self.hand)
        if words is not None:
            what = "step" if stage == "workspace" else "try"
            common.banner(surface, a, words[0] + f" — the {what} is repeated", words[1])
        self.draw_status(surface)

    def _draw_workspace(self, surface: pygame.Surface) -> None:
        from therapy.calibration import CALIBRATION_DIRECTIONS

        w, h = surface.get_size()
        a = self.app.assets
        if self.cal.done:
            common.text(surface, a, "Done", (w // 2, 130), 60, common.GOOD, anchor="center")
        else:
            common.fit_text(surface, a, self.cal.prompt, pygame.Rect(40, 110, w - 80, 44), 40,
                            common.ACCENT, anchor="center")
            held = min(1.0, self.cal.held_s / self.cal.protocol.hold_s)
            bar = pygame.Rect(w // 2 - 200, 162, 400, 24)
            pygame.draw.rect(surface, common.SHADOW, bar, border_radius=6)
            pygame.draw.rect(surface, common.GOOD, pygame.Rect(bar.x, bar.y, int(400 * held),
                                                               bar.h), border_radius=6)
            if self.interrupted:
                self.label(surface, f"steps repeated after a stop: {self.interrupted}",
                           (40, 196), 22)
        # top view (x lateral, y forward) and front view (x lateral, z up) of the box
        lo, hi = self.ws.lower, self.ws.upper
        bottom = h - (common.FOOTER_H if not self.cal.done else 100) - 50
        for i, (ax, name) in enumerate(((1, "top view"), (2, "front view"))):
            box = pygame.Rect(60 + i * (w // 2), 260, w // 2 - 120, max(60, bottom - 260))
            pygame.draw.rect(surface, common.PANEL, box)
            pygame.draw.rect(surface, common.STEEL, box, 2)
            self.label(surface, name, (box.x, box.y - 30), 22)

            def px(p: np.ndarray, box: pygame.Rect = box, ax: int = ax) -> tuple[int, int]:
                u = (p[0] - lo[0]) / (hi[0] - lo[0])
                v = (p[ax] - lo[ax]) / (hi[ax] - lo[ax])
                return int(box.x + u * box.w), int(box.bottom - v * box.h)

            for d in CALIBRATION_DIRECTIONS:
                p = self.cal.extreme(d)
                if p is None:
                    continue
                pygame.draw.circle(surface, common.GOOD, px(p), 7)
            pygame.draw.circle(surface, common.HAND, px(np.array(self.hand.position)), 10)

    def _draw_grip(self, surface: pygame.Surface) -> None:
        """The grip test: the prompt and the time left in its phase, the live force on a
        bar to the sensor's full scale with the try's peak, and the tries so far."""
        from therapy.grip_test import best_words

        w, h = surface.get_size()
        a = self.app.assets
        g = self.grip
        if g is None:  # skipped before it began
            return
        fs = g.full_scale_n
        if self.saved is not None and not self.grip_only:
            common.fit_text(surface, a, self.message.split(" Grip test")[0],
                            pygame.Rect(40, RECORDS_TOP + 62, w - 80, 30), 24, common.MUTED)
        colour = common.BAD if g.phase == "squeeze" else common.ACCENT
        if g.done:
            common.fit_text(surface, a, "Grip test done", pygame.Rect(40, 110, w - 80, 56),
                            52, common.GOOD, anchor="center")
        else:
            common.fit_text(surface, a, g.prompt, pygame.Rect(40, 104, w - 80, 48), 42,
                            colour, anchor="center")
            common.fit_text(surface, a, f"{g.seconds_left:.0f} s", pygame.Rect(
                40, 156, w - 80, 40), 36, common.INK, anchor="center")
        bar = pygame.Rect(80, 222, w - 160, 44)
        pygame.draw.rect(surface, common.SHADOW, bar, border_radius=8)
        force = 0.0 if g.done else g.force_n
        pygame.draw.rect(surface, common.GOOD, pygame.Rect(
            bar.x, bar.y, int(bar.w * min(1.0, force / fs)), bar.h), border_radius=8)
        if g.phase == "squeeze":
            x = bar.x + int(bar.w * min(1.0, g.peak_n / fs))
            pygame.draw.line(surface, common.INK, (x, bar.y - 6), (x, bar.bottom + 6), 4)
        common.text(surface, a, f"grip {force:.0f} N", (bar.x, bar.bottom + 8), 24,
                    common.INK)
        common.text(surface, a, f"sensor's full scale {fs:.0f} N", (bar.right,
                                                                   bar.bottom + 8), 24,
                    common.MUTED, anchor="topright")
        y = bar.bottom + 56
        for t in g.tries:
            flag = " — at the sensor's full scale" if t.at_full_scale else (
                " — no squeeze detected" if t.missed else "")
            common.fit_text(surface, a, f"try {t.number}: {t.value_n:.0f} N{flag}",
                            pygame.Rect(80, y, w - 160, 34), 30, common.INK)
            y += 40
        if g.done:
            res = g.result()
            common.fit_text(surface, a, f"best: {best_words(res.best_n, fs)}",
                            pygame.Rect(80, y + 6, w - 160, 44), 38, common.ACCENT)
        elif self.interrupted:
            self.label(surface, f"repeated after a stop: {self.interrupted}", (80, y), 22)
        if self.vp is None and not g.done:
            self.label(surface, f"mouse squeeze {self.mouse_grip_n:.0f} N (left button; "
                       "wheel sets it)", (40, h - common.FOOTER_H - 110), 22)


# -- the therapist's view of a session's trials --------------------------------------------
class SessionResultsScene(FormScene):
    """The technical results of a patient's recorded sessions, newest first: how the
    session ended and, per trial, result, duration, movement time, path-length ratio,
    peak speed and SPARC, each column explained under the table."""

    name = "session_results"

    def enter(self, payload: dict[str, Any]) -> None:
        self.pid = payload["patient_id"]
        self.sessions = [s for s in reversed(self.app.records.sessions_for(self.pid))
                         if s["mode"] in ("game", "passive")]
        self.at = 0
        self.trials = self._trials()
        super().enter(payload)

    def _trials(self) -> list[dict[str, Any]]:
        if not self.sessions:
            return []
        return self.app.records.trials_for(self.sessions[self.at]["id"])

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        bw = min(230, (w - 100) // 3)
        self.button("newer", "Newer", pygame.Rect(w - 3 * bw - 60, h - 80, bw, 60))
        self.button("older", "Older", pygame.Rect(w - 2 * bw - 40, h - 80, bw, 60))
        self.button("back", "Back", pygame.Rect(w - bw - 20, h - 80, bw, 60))
        if self.at == 0:
            self.buttons["newer"].disable()
        if self.at >= len(self.sessions) - 1:
            self.buttons["older"].disable()

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("therapist", {"patient_id": self.pid})
        if key in ("newer", "older"):
            self.at = max(0, min(len(self.sessions) - 1, self.at + (1 if key == "older"
                                                                     else -1)))
            self.trials = self._trials()
            self.layout(self.app.size)
        return None

    def _healthy(self) -> tuple[dict[str, Any], str]:
        """The healthy ranges of the shown session's task on its robot (totals for its
        length) and their note (`therapy.norms`); none for passive sessions."""
        from therapy.norms import default_norms, game_ranges, level_note

        if not self.sessions or self.sessions[self.at]["mode"] != "game":
            return {}, ""
        s = self.sessions[self.at]
        p = s["params"]
        norms, _ = default_norms()
        return (game_ranges(norms, s["robot"], p.get("game"), p.get("duration_s")),
                level_note(norms, p.get("level")))

    def heading(self) -> str:
        if not self.sessions:
            return "No recorded sessions yet."
        s = self.sessions[self.at]
        p = s["params"]
        when = str(s["started_at"])[:16].replace("T", " ")
        ended = (display(END_NAMES, s.get("end_reason")) if s.get("ended_at") else
                 "still open")
        what = TITLES.get(p.get("game"), p.get("game") or "passive motion")
        extra = (f" · level {p['level']} · {display(MODE_NAMES, p.get('assist'))}"
                 if s["mode"] == "game" else "")
        return f"{what}{extra} · {when} UTC · {ended}"

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        w, h = surface.get_size()
        a = self.app.assets
        n = len(self.sessions)
        common.fit_text(surface, a, f"Session results · {self.pid}",
                        pygame.Rect(40, RECORDS_TOP + 6, w - 80, 56), 48)
        common.fit_text(surface, a, (f"session {self.at + 1} of {n} (newest first): " if n
                                     else "") + self.heading(),
                        pygame.Rect(40, RECORDS_TOP + 66, w - 80, 36), 28, common.ACCENT)
        healthy, note = self._healthy()
        if self.trials:
            score = sum(int(t["points"]) for t in self.trials)
            duration = self.sessions[self.at]["params"].get("duration_s")
            common.fit_text(surface, a, totals_words(self.trials, score, healthy, note,
                                                     duration),
                            pygame.Rect(40, RECORDS_TOP + 104, w - 80, 32), 26, common.INK)
        draw_trial_table(surface, a, self.trials[-20:],
                         pygame.Rect(40, RECORDS_TOP + 146, w - 80, h - RECORDS_TOP - 146 - 100),
                         healthy=healthy, note=note, summary=self.trials)
        self.draw_status(surface)


# -- reports -----------------------------------------------------------------------------
class ReportScene(FormScene):
    """The patient's progress report on screen: the plots (`therapy.reports.report_image`:
    trends per task and level, the workspace from the calibrations, the grip from the
    grip tests, the latest session's hand paths) or, with "Measures", every measure of
    each task's latest session, of the latest calibration and of the latest grip test in
    one line, with the healthy virtual patient's range next to the patient's value
    (`therapy.reports.measure_sections`), page by page; saves the PDF next to the
    records."""

    name = "report"
    #: the measures view's text sizes [px]: headings, lines, the note on the norms
    HEAD_PX, LINE_PX, NOTE_PX = 26, 22, 20

    def enter(self, payload: dict[str, Any]) -> None:
        self.pid = payload["patient_id"]
        self.image: pygame.Surface | None = None
        self.view = "plots"
        self.page = 0
        self.pages: list[list[tuple[str, int, tuple[int, int, int], int, int]]] = []
        super().enter(payload)

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        bw = min(230, (w - 100) // 4)
        self.button("view", "Plots" if self.view == "measures" else "Measures",
                    pygame.Rect(w - 4 * bw - 80, h - 80, bw, 60))
        self.button("pdf", "Save PDF", pygame.Rect(w - 2 * bw - 40, h - 80, bw, 60))
        self.button("back", "Back", pygame.Rect(w - bw - 20, h - 80, bw, 60))
        # the status line ("Saved …") above the buttons, never under them
        self.status_rect = pygame.Rect(40, h - 114, max(0, w - 80), 30)
        if self.view == "plots":
            from game.render.report_view import report_surface
            from therapy.reports import report_image

            rgb = report_image(self.app.db_path, self.pid, (w - 40, h - 230))
            self.image = report_surface(rgb)
            return
        self.pages = self._pages(pygame.Rect(40, 84, w - 80, h - 84 - 134))
        self.page = min(self.page, len(self.pages) - 1)
        if len(self.pages) > 1:
            self.button("page", f"Page {self.page + 1} of {len(self.pages)} ›",
                        pygame.Rect(w - 3 * bw - 60, h - 80, bw, 60))

    def measure_lines(self) -> list[tuple[str, str]]:
        """(text, style: "head", "line" or "note") of the measures view."""
        from therapy.norms import default_norms
        from therapy.reports import measure_sections, norms_words, session_summaries

        norms, why = default_norms()
        sums = session_summaries(self.app.records, self.pid)
        out = [(norms_words(norms, why), "note")]
        if not sums:
            return [*out, ("No sessions recorded for this patient.", "head")]
        for heading, lines in measure_sections(sums, norms):
            out.append((heading, "head"))
            out += [(ln, "line") for ln in lines]
        return out

    def _pages(self, area: pygame.Rect
               ) -> list[list[tuple[str, int, tuple[int, int, int], int, int]]]:
        """The measures wrapped to `area`'s width and cut into pages of its height: per
        page its lines (text, size, colour, x, y)."""
        a = self.app.assets
        style = {"head": (self.HEAD_PX, common.ACCENT, 0),
                 "line": (self.LINE_PX, common.INK, 24),
                 "note": (self.NOTE_PX, common.MUTED, 0)}
        pages: list[list[tuple[str, int, tuple[int, int, int], int, int]]] = [[]]
        y = area.y
        for text, kind in self.measure_lines():
            size, colour, indent = style[kind]
            wrapped = common.wrap_lines(a, text, size, area.w - indent - 24)
            lh = common.font(a, size).get_linesize()
            gap = 8 if kind == "head" else 0
            block = gap + len(wrapped) * lh
            if y + block > area.bottom and pages[-1]:
                pages.append([])
                y = area.y
            y += gap
            for i, ln in enumerate(wrapped):
                pages[-1].append((ln, size, colour, area.x + indent + (24 if i else 0), y))
                y += lh
        return pages

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("therapist", {"patient_id": self.pid})
        if key == "view":
            self.view = "measures" if self.view == "plots" else "plots"
            self.page = 0
            self.layout(self.app.size)
        elif key == "page":
            self.page = (self.page + 1) % max(1, len(self.pages))
            self.layout(self.app.size)
        if key == "pdf":
            from datetime import date

            from therapy.reports import build_report

            out = self.app.db_path.parent / "reports" / f"{self.pid}-{date.today()}.pdf"
            try:
                build_report(self.app.db_path, self.pid, out)
            except (OSError, ValueError) as e:
                self.error = f"Report not saved: {e}"
                return None
            self.message = f"Saved {out}"
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        w, _ = surface.get_size()
        what = "measures against the healthy range" if self.view == "measures" else ""
        common.fit_text(surface, self.app.assets, f"Progress report · {self.pid}"
                        + (f" · {what}" if what else ""), pygame.Rect(20, 16, w - 40, 52), 44)
        if self.view == "plots":
            if self.image is not None:
                surface.blit(self.image, (20, 80))
        elif self.pages:
            for text, size, colour, x, y in self.pages[self.page]:
                common.text(surface, self.app.assets, text, (x, y), size, colour)
        self.draw_status(surface)
