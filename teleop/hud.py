"""A small pygame HUD: the sticks, guidance state, a V bar, battery and link.

It also gives the keyboard pilot a window to receive keys. Redrawn at 20 Hz
(every 5th step), so it costs the 100 Hz loop little.
"""
from __future__ import annotations

import math

REDRAW_EVERY = 5
SIZE = (520, 230)


class Hud:
    def __init__(self, title: str = "crazy_safegil teleop"):
        import pygame

        from crazy_safegil.teleop.pilots import init_pygame

        init_pygame()
        pygame.font.init()
        self.pg = pygame
        self.screen = pygame.display.set_mode(SIZE)
        pygame.display.set_caption(title)
        self.font = pygame.font.Font(None, 22)
        self._n = 0

    def draw(self, app, obs, pilot_deg, rec, value_m) -> None:
        self._n += 1
        if self._n % REDRAW_EVERY:
            return
        pg, s = self.pg, self.screen
        s.fill((20, 22, 26))
        lim = app.cfg.max_angle_deg
        # Right stick: roll (x) and pitch (up = forward); the disturbance as a red dot.
        self._stick((20, 20), pilot_deg[0] / lim, -pilot_deg[1] / lim, (float(rec.d[0]) / lim, -float(rec.d[1]) / lim))
        self._stick((150, 20), 0.0, 0.0, None)
        lines = [
            f"state: {app.state}   guidance: {'ON' if app.guidance_on else 'off'}   dbar {float(rec.dbar):.2f}",
            f"d = ({float(rec.d[0]):+.1f}, {float(rec.d[1]):+.1f}) deg   V = {value_m:.2f} m",
            f"battery {obs.get('pm.vbat', math.nan):.2f} V   link {'LOST' if app.link_lost else 'ok'}",
            f"episode {'REC' if app._ep is not None else '-'}  recorded {len(app.episodes)}",
        ]
        for i, text in enumerate(lines):
            s.blit(self.font.render(text, True, (230, 230, 230)), (280, 20 + 26 * i))
        # V bar: red below the filter margin, green above 1 m.
        frac = 0.0 if not math.isfinite(value_m) else max(0.0, min(1.0, value_m / 1.0))
        colour = (200, 60, 50) if value_m < app.cfg.filter_margin_m else (80, 180, 90)
        pg.draw.rect(s, (70, 70, 70), (280, 140, 220, 18), 1)
        pg.draw.rect(s, colour, (281, 141, int(218 * frac), 16))
        pg.display.flip()

    def _stick(self, origin, x: float, y: float, extra) -> None:
        pg, s = self.pg, self.screen
        ox, oy = origin
        pg.draw.rect(s, (90, 90, 90), (ox, oy, 110, 110), 1)
        cx, cy = ox + 55, oy + 55
        pg.draw.circle(s, (240, 240, 240), (int(cx + 50 * x), int(cy + 50 * y)), 6)
        if extra is not None:
            pg.draw.circle(s, (230, 60, 60), (int(cx + 50 * (x + extra[0])), int(cy + 50 * (y + extra[1]))), 4)
