"""Top-down pygame rendering of a `PreCrashEnv` in world coordinates (ISO 8855: x forward, y left).

highway-env's own graphics draw y downwards (a mirrored scene for our y-left
frame), so they are not used: here screen y grows upwards with world y.
`view_of` snapshots what the picture needs; `Renderer.draw` only draws it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pygame
from highway_env.road.lane import LineType

BACKGROUND = (70, 90, 70)
ROAD = (100, 100, 100)
LINE = (235, 235, 235)
COLOURS = {"ego": (40, 90, 230), "target": (220, 70, 55), "occluder": (170, 170, 175)}
ESTIMATE = (255, 220, 0)
FOV = (120, 200, 255, 40)  # RGBA: translucent so the road stays readable under the wedges
HUD_TEXT, HUD_ALERT = (240, 240, 240), (255, 60, 60)
STRIPE_LENGTH, STRIPE_SPACING = 3.0, 4.33  # m, as highway-env
ARC_POINTS = 24


@dataclass(frozen=True)
class RenderView:
    """One frame's content, all poses in world coordinates."""

    lanes: tuple  # ((start xy), (end xy), width, (line type right side, line type left side)), ...
    boxes: tuple  # (kind, (x, y, heading, length, width)), ego first
    mounts: tuple  # (x, y, boresight, fov_half, max_range), ...
    estimates: tuple  # (x, y, heading, length, width), ...
    estimated_ttc: tuple  # s per estimate, inf = none
    true_ttc: float
    time: float
    reversible_on: bool
    reversible_readiness: float
    fired: bool
    irreversible_time: float | None
    outcome: str
    collision_time: float | None
    family: str
    sensor: str
    detections: tuple = ()  # (x, y, doppler m/s) of the radar frame, world frame


def view_of(env) -> RenderView:
    """Snapshot of `env` (the unwrapped `PreCrashEnv`), estimates moved from the fusion frame to the world."""
    w, r, sensor = env.world, env.restraints, env._settings.sensor
    ox, oy, oh = w.sensor_origin(sensor)
    c, s = math.cos(oh), math.sin(oh)

    def to_world(x: float, y: float) -> tuple[float, float]:
        return ox + c * x - s * y, oy + s * x + c * y

    lanes = tuple((tuple(map(float, ln.start)), tuple(map(float, ln.end)), float(ln.width), tuple(ln.line_types))
                  for ln in env.road.network.lanes_list())
    boxes = tuple((v.kind, tuple(map(float, v.box()))) for v in (w.ego, *w.others))
    mounts = tuple((*to_world(m.x, m.y), oh + m.yaw, sensor.fov_half_rad, sensor.max_range_m) for m in sensor.mounts)
    estimates = tuple((*to_world(e.x, e.y), oh + e.heading, e.length, e.width) for e in env.estimates)
    pc = env.pointcloud
    detections = tuple((*to_world(float(x), float(y)), float(d)) for x, y, d in zip(pc.x, pc.y, pc.doppler))
    return RenderView(
        lanes=lanes, boxes=boxes, mounts=mounts, estimates=estimates,
        estimated_ttc=tuple(float(t) for t in env.estimated_ttc),
        true_ttc=0.0 if env.collision_time is not None else float(env.true_ttc()),
        time=float(env.time), reversible_on=r.reversible_on, reversible_readiness=r.reversible_readiness(env.time),
        fired=r.fired, irreversible_time=r.irreversible_time, outcome=env.outcome,
        collision_time=env.collision_time, family=env.scenario.family, sensor=sensor.name, detections=detections,
    )


def _ms(t: float) -> str:
    return f"{1000.0 * t:.0f} ms" if math.isfinite(t) else "inf"


def _darker(c: tuple) -> tuple:
    return tuple(int(0.5 * v) for v in c[:3])


class Renderer:
    """Draws `RenderView`s offscreen ('rgb_array') or into a window ('human'), centred on the ego."""

    def __init__(self, config: dict, render_mode: str) -> None:
        self.mode = render_mode
        self.size = (int(config["screen_width"]), int(config["screen_height"]))
        self.scale = float(config["scaling"])
        fx, fy = config.get("centering_position", [0.5, 0.5])
        self.anchor = (fx * self.size[0], fy * self.size[1])
        self.show_fov = bool(config.get("show_fov", True))
        self.fps = float(config["policy_frequency"]) if config.get("real_time_rendering") else 0.0
        # far enough that any wedge starting in view leaves the screen, short enough to stay cheap
        self.view_radius = math.hypot(*self.size) / self.scale
        self._arc = np.linspace(-1.0, 1.0, ARC_POINTS)  # wedge arc as fractions of the half FoV, made once
        pygame.font.init()
        self.font = pygame.font.Font(None, 18)
        self._text_cache: dict[tuple, pygame.Surface] = {}
        self.surface = pygame.Surface(self.size, 0, 32)  # 32 bit: pixels3d needs a 24/32-bit surface
        self.overlay = pygame.Surface(self.size, pygame.SRCALPHA)  # FoV wedges, blended in one blit
        self.display = None
        self.clock = pygame.time.Clock()
        self.centre = (0.0, 0.0)

    # --- geometry ---------------------------------------------------------
    def px(self, x: float, y: float) -> tuple[int, int]:
        """World point to screen pixel; screen y is flipped so that world y (left) points up."""
        return (round(self.anchor[0] + (x - self.centre[0]) * self.scale),
                round(self.anchor[1] - (y - self.centre[1]) * self.scale))

    def _box_points(self, x, y, h, length, width, f0=-0.5, f1=0.5, w0=-0.5, w1=0.5) -> list:
        """Screen corners of the part [f0, f1] x [w0, w1] (fractions of length and width) of a box."""
        c, s = math.cos(h), math.sin(h)
        return [self.px(x + c * a * length - s * b * width, y + s * a * length + c * b * width)
                for a, b in ((f1, w1), (f1, w0), (f0, w0), (f0, w1))]

    def _visible_s(self, start, end) -> tuple[float, float, float, float, float] | None:
        """The stretch [s0, s1] of a straight lane within the view radius, with its direction (ux, uy)."""
        dx, dy = end[0] - start[0], end[1] - start[1]
        length = math.hypot(dx, dy)
        ux, uy = dx / length, dy / length
        px, py = self.centre[0] - start[0], self.centre[1] - start[1]
        lateral = abs(px * uy - py * ux)
        if lateral > self.view_radius:
            return None
        half = math.sqrt(self.view_radius ** 2 - lateral ** 2)
        along = px * ux + py * uy
        s0, s1 = max(0.0, along - half), min(length, along + half)
        return (s0, s1, ux, uy, length) if s1 > s0 else None

    # --- drawing -------------------------------------------------------------
    def draw(self, view: RenderView) -> np.ndarray | None:
        self.centre = next(b[:2] for k, b in view.boxes if k == "ego")
        surf = self.surface
        surf.fill(BACKGROUND)
        self._draw_road(view.lanes)
        if self.show_fov:
            self._draw_fov(view.mounts)
        for kind, box in view.boxes:
            colour = COLOURS.get(kind, COLOURS["target"])
            pygame.draw.polygon(surf, colour, self._box_points(*box))
            pygame.draw.polygon(surf, _darker(colour), self._box_points(*box), 2)
            # windscreen-like bar behind the front: shows the heading, leaves the box centre in the fill colour
            pygame.draw.polygon(surf, _darker(colour), self._box_points(*box, 0.28, 0.4, -0.35, 0.35))
        self._draw_detections(view.detections)
        for box, ttc in zip(view.estimates, view.estimated_ttc):
            pts = self._box_points(*box)
            pygame.draw.polygon(surf, ESTIMATE, pts, 2)
            self._blit_text(f"TTC {_ms(ttc)}", ESTIMATE, (max(p[0] for p in pts) + 3, min(p[1] for p in pts)))
        self._draw_hud(view)
        if self.mode == "human":
            return self._show()
        # one copy from a locked view (array3d + transpose + contiguous copy costs three times more)
        pixels = pygame.surfarray.pixels3d(surf)
        frame = pixels.transpose(1, 0, 2).copy()
        del pixels  # unlocks the surface for the next frame
        return frame

    def _draw_detections(self, detections) -> None:
        """Radar detections as dots: blue approaching, red receding, white near zero Doppler."""
        for x, y, d in detections:
            k = max(-1.0, min(1.0, d / 10.0))
            colour = (255, int(255 * (1 - k)), int(255 * (1 - k))) if k > 0 else (int(255 * (1 + k)), int(255 * (1 + k)), 255)
            pygame.draw.circle(self.surface, colour, self.px(x, y), 2)

    def _draw_road(self, lanes) -> None:
        surf = self.surface
        for start, end, width, _ in lanes:  # all surfaces first, so no strip covers another's lines
            vis = self._visible_s(start, end)
            if vis is not None:
                s0, s1, ux, uy, _ = vis
                nx, ny, hw = -uy, ux, 0.5 * width
                a, b = (start[0] + ux * s0, start[1] + uy * s0), (start[0] + ux * s1, start[1] + uy * s1)
                pygame.draw.polygon(surf, ROAD, [self.px(a[0] + nx * hw, a[1] + ny * hw),
                                                 self.px(b[0] + nx * hw, b[1] + ny * hw),
                                                 self.px(b[0] - nx * hw, b[1] - ny * hw),
                                                 self.px(a[0] - nx * hw, a[1] - ny * hw)])
        for start, end, width, line_types in lanes:
            vis = self._visible_s(start, end)
            if vis is None:
                continue
            s0, s1, ux, uy, _ = vis
            for side, kind in enumerate(line_types):  # side 0 at lateral -width/2 (right), 1 at +width/2
                lat = (side - 0.5) * width
                ox, oy = start[0] - uy * lat, start[1] + ux * lat
                if kind in (LineType.CONTINUOUS, LineType.CONTINUOUS_LINE):
                    pygame.draw.line(surf, LINE, self.px(ox + ux * s0, oy + uy * s0), self.px(ox + ux * s1, oy + uy * s1), 2)
                elif kind == LineType.STRIPED:
                    # dashes at fixed lane abscissae, so they move past as the ego drives
                    k = math.floor(s0 / STRIPE_SPACING)
                    while k * STRIPE_SPACING < s1:
                        d0, d1 = k * STRIPE_SPACING, k * STRIPE_SPACING + STRIPE_LENGTH
                        pygame.draw.line(surf, LINE, self.px(ox + ux * d0, oy + uy * d0), self.px(ox + ux * d1, oy + uy * d1), 2)
                        k += 1

    def _draw_fov(self, mounts) -> None:
        self.overlay.fill((0, 0, 0, 0))
        for x, y, boresight, half, max_range in mounts:
            r = min(max_range, self.view_radius)
            arc = [self.px(x + r * math.cos(boresight + a), y + r * math.sin(boresight + a))
                   for a in (half * self._arc).tolist()]
            wedge = [self.px(x, y), *arc]
            pygame.draw.polygon(self.overlay, FOV, wedge)
            pygame.draw.lines(self.overlay, FOV[:3] + (110,), True, wedge, 1)  # edges: overlapping wedges stay apart
        self.surface.blit(self.overlay, (0, 0))

    def _blit_text(self, text: str, colour: tuple, pos: tuple[int, int]) -> int:
        key = (text, colour)
        img = self._text_cache.get(key)
        if img is None:
            if len(self._text_cache) > 512:  # times and TTCs change every frame: keep the cache bounded
                self._text_cache.clear()
            img = self._text_cache[key] = self.font.render(text, True, colour)
        self.surface.blit(img, pos)
        return img.get_height()

    def _draw_hud(self, v: RenderView) -> None:
        est = min(v.estimated_ttc, default=math.inf)
        lines = [
            (f"t = {v.time:.3f} s   {v.family} / {v.sensor}", HUD_TEXT),
            (f"TTC true {_ms(v.true_ttc)}   est {_ms(est)}", HUD_TEXT),
            (f"reversible {'ON' if v.reversible_on else 'off'}  {100.0 * v.reversible_readiness:.0f} %", HUD_TEXT),
        ]
        if v.fired:
            lines.append((f"FIRED at {v.irreversible_time:.3f} s", HUD_ALERT))
        lines.append((f"outcome: {v.outcome}", HUD_TEXT))
        if v.collision_time is not None:
            lines.append((f"collision at {v.collision_time:.3f} s", HUD_ALERT))
        pygame.draw.rect(self.surface, (20, 20, 20), (4, 4, 230, 8 + 15 * len(lines)))
        y = 8
        for text, colour in lines:
            self._blit_text(text, colour, (8, y))
            y += 15

    def _show(self) -> None:
        if self.display is None:
            pygame.display.init()
            self.display = pygame.display.set_mode(self.size)
            pygame.display.set_caption("precrash-env")
        self.display.blit(self.surface, (0, 0))
        pygame.display.flip()
        pygame.event.pump()  # keeps the window responsive; the env owns the loop
        if self.fps > 0:
            self.clock.tick(self.fps)
        return None

    def close(self) -> None:
        if self.display is not None:
            pygame.display.quit()
            self.display = None
