"""The 3D scene: three linear stages, each with its rail, a carriage at the measured position and a
translucent ghost at the desired one, soft-limit stops labelled with their values, and a live
readout label.

The readouts stand still, behind each rail's left end, and the soft-limit values in front of
the stops: labels that followed the carriages overlapped each other (and were resent with every
move).  The camera frames the machine to fill the part of the view the controls leave free
(see :data:`MACHINE_OF_VIEW_HEIGHT`).

Geometry comes from the config: a rail spans its axis's soft limits, the stages stand
``stage_spacing_mm`` apart.  Scene units are metres (1 unit = 1000 mm) so that viser's default
grid and camera speeds feel right for a machine of this size.  The carriage's colour is its
following error as a share of the trip limit at the current speed: green well inside, amber
past half, red at the limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MM = 1e-3
"""Scene units per millimetre."""
CARRIAGE_MM = (16.0, 24.0, 12.0)
"""Carriage size along the rail, across it and up [mm]."""
RAIL_MM = (4.0, 4.0)
"""Rail cross-section, width and height [mm]."""
GREEN = np.array([46.0, 160.0, 67.0])
AMBER = np.array([230.0, 160.0, 0.0])
RED = np.array([214.0, 40.0, 40.0])
GREY = np.array([140.0, 140.0, 140.0])
NO_SHADOW: dict[str, Any] = {"cast_shadow": False, "receive_shadow": False}


def following_colour(share_of_limit: float, armed: bool) -> tuple[int, int, int]:
    """RGB of a carriage whose following error is ``share_of_limit`` of its trip limit (0 = none, 1 = trip).

    Grey when the axes are not under control (disabled, fault, e-stop): the colour then says
    nothing about following.
    """
    if not armed or not np.isfinite(share_of_limit):
        c = GREY
    elif share_of_limit <= 0.5:
        c = GREEN + (AMBER - GREEN) * (share_of_limit / 0.5)
    else:
        c = AMBER + (RED - AMBER) * min(1.0, (share_of_limit - 0.5) / 0.5)
    r, g, b = (round(float(v)) for v in c)
    return r, g, b


FOV_RAD = np.deg2rad(50.0)
"""The camera's vertical field of view: narrower than viser's 75° default, so that the near and
far stages differ less in size."""
ELEVATION_RAD = np.deg2rad(55.0)
"""The camera looks down on the stages from the front at this angle: the rails stack on screen
with room between them for their labels."""
MACHINE_OF_VIEW_HEIGHT = 0.5
"""The machine's width along the rails, as a share of the 3D view's height.  The plots dock left
and take their width from the view; the controls float over its right side.  At 1280×800 the
view is ~815×750 px and the part the controls leave free ~415 px wide (0.55 of the height): the
machine fills it.  At 1920×1080 (1455×1030, ~1055 free) it is shown 1.4 times larger, centred."""
SHIFT_OF_VIEW_HEIGHT = 0.23
"""How far left of the view's centre the machine's centre is shown, as a share of the view's
height: the free part's centre is 0.27 of it left at 1280×800 and 0.19 at 1920×1080."""
FRAME_MARGIN_MM = 25.0
"""Room left and right of the stops in the framing [mm]."""
READOUT_OFFSET_MM = 16.0
"""A readout sits this far behind its rail (beyond the carriage's half-width) [mm]."""
LIMIT_LABEL_OFFSET_MM = 14.0
"""A soft-limit value sits this far in front of its stop [mm]."""
READOUT_FONT_SCALE = 1.25
LIMIT_FONT_SCALE = 1.1
"""Label text sizes (viser's screen scale): labels are drawn into the 3D view, which software
WebGL draws at half the pixel ratio, so text smaller than this blurs."""


def framing_distance_mm(width_mm: float) -> float:
    """How far from the machine's centre the camera stands so that ``width_mm`` (along the rails)
    spans :data:`MACHINE_OF_VIEW_HEIGHT` of the view's height [mm]."""
    view_height_per_distance = 2 * np.tan(FOV_RAD / 2)
    return float(width_mm / (MACHINE_OF_VIEW_HEIGHT * view_height_per_distance))


def limit_text(value_mm: float) -> str:
    """A soft limit as its label shows it: ``-5 mm``, ``105 mm`` (the minus a real one)."""
    return f"{value_mm:g} mm".replace("-", "−")


POSITION_RESOLUTION_MM = 1e-3
"""A carriage or ghost is moved only when its position changed by this much [mm] (1 µm, far below a
pixel): viser's client renders on demand, so a scene at rest sends nothing and draws nothing."""


@dataclass
class StageNodes:
    carriage: Any
    ghost: Any
    label: Any
    colour: tuple[int, int, int] = (0, 0, 0)
    shown_mm: float = float("nan")
    """The carriage position last sent [mm]."""
    ghost_mm: float = float("nan")
    """The ghost position last sent [mm]."""
    text: str = ""
    """The readout last sent."""


def moved(last_mm: float, now_mm: float) -> bool:
    """Whether ``now_mm`` differs from ``last_mm`` (NaN: never sent) by :data:`POSITION_RESOLUTION_MM`."""
    return not abs(now_mm - last_mm) < POSITION_RESOLUTION_MM


FLOOR_CELL_RGB = (205, 205, 205)
FLOOR_SECTION_RGB = (150, 150, 150)


def floor_lines(
    x_mm: tuple[float, float], y_mm: tuple[float, float], cell_mm: float, section_mm: float
) -> tuple[FloatArray, NDArray[np.uint8]]:
    """A floor grid over ``x_mm`` × ``y_mm`` [mm] as line segments: a line every ``cell_mm``
    from the origin, in a darker colour every ``section_mm``.  Returns the segments' end points
    (n, 2, 3) [mm] (z = 0) and their colours (n, 2, 3) RGB."""
    segments: list[tuple[tuple[float, float], tuple[float, float], bool]] = []
    for axis, (lo, hi), (other_lo, other_hi) in ((0, x_mm, y_mm), (1, y_mm, x_mm)):
        for k in range(int(np.ceil(lo / cell_mm)), int(np.floor(hi / cell_mm)) + 1):
            at = k * cell_mm
            section = abs(at / section_mm - round(at / section_mm)) < 1e-9
            ends = ((at, other_lo), (at, other_hi)) if axis == 0 else ((other_lo, at), (other_hi, at))
            segments.append((ends[0], ends[1], section))
    points = np.zeros((len(segments), 2, 3))
    colours = np.zeros((len(segments), 2, 3), dtype=np.uint8)
    for i, (a, b, section) in enumerate(segments):
        points[i, 0, :2], points[i, 1, :2] = a, b
        colours[i] = FLOOR_SECTION_RGB if section else FLOOR_CELL_RGB
    return points, colours


class Scene:
    """Builds the stages in a viser scene once, then moves them with :meth:`update`."""

    def __init__(self, viser_server: Any, soft_min_mm: FloatArray, soft_max_mm: FloatArray, spacing_mm: float) -> None:
        self._server = viser_server
        self._y_mm = np.array([-spacing_mm, 0.0, spacing_mm])
        scene = viser_server.scene
        lo, hi = float(np.min(soft_min_mm)), float(np.max(soft_max_mm))
        centre_mm = 0.5 * (lo + hi)
        span_mm = hi - lo
        # No shadows anywhere: they cost a render pass per light, and a browser without a GPU
        # (software WebGL) then draws a handful of frames a second. viser's key light casts by
        # default (three cascades, each a shadow map cleared every frame even with no mesh
        # casting): measured in headless Chromium while moving, 17 ms of the GPU process per
        # frame with it, 13 ms without.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        # No environment map: viser's client lights the scene with a default HDRI otherwise, and
        # prefiltering it (PMREM, dozens of render passes) plus the PBR shaders that sample it took
        # a software-WebGL browser 6-8.6 s of GPU-process work before the first frame, then ~130 ms
        # a frame for the next second (headless Chromium, SwiftShader, 1280×800: first frame 0.1-0.3 s
        # without it).  The stages are flat-coloured boxes: the default lights show them as well.
        scene.configure_environment_map(hdri=None, environment_intensity=0.0)
        # The floor as line segments, not viser's grid: the grid is a plane whose fragment shader
        # draws the lines for every pixel it covers, and a software-WebGL browser drew 19-25
        # frames/s with it, 29-31 with these segments (headless Chromium, SwiftShader, 1280×800,
        # stages moving).
        floor_points, floor_colours = floor_lines(
            (lo - 40.0, hi + 40.0), (-spacing_mm - 40.0, spacing_mm + 40.0), cell_mm=10.0, section_mm=50.0
        )
        scene.add_line_segments(
            "/floor",
            floor_points * MM,
            floor_colours,
            thickness=2.0,  # screen pixels: one device pixel at software GL's half pixel ratio
            thickness_units="screen",
            position=(0.0, 0.0, -14.0 * MM),
        )
        self.stages: list[StageNodes] = []
        for axis in range(3):
            a_lo, a_hi = float(soft_min_mm[axis]), float(soft_max_mm[axis])
            y = float(self._y_mm[axis]) * MM
            length = a_hi - a_lo + CARRIAGE_MM[0]
            scene.add_box(
                f"/axis{axis}/rail",
                color=(90, 96, 110),
                **NO_SHADOW,
                dimensions=(length * MM, RAIL_MM[0] * MM, RAIL_MM[1] * MM),
                position=(0.5 * (a_lo + a_hi) * MM, y, -8.0 * MM),
            )
            for name, x in (("min", a_lo - 0.5 * CARRIAGE_MM[0] - 2.0), ("max", a_hi + 0.5 * CARRIAGE_MM[0] + 2.0)):
                # End stops sit just beyond where the carriage's centre reaches its soft limit.
                scene.add_box(
                    f"/axis{axis}/stop_{name}",
                    color=(200, 60, 60),
                    dimensions=(3 * MM, 20 * MM, 16 * MM),
                    **NO_SHADOW,
                    position=(x * MM, y, -2.0 * MM),
                )
            ghost = scene.add_box(
                f"/axis{axis}/desired",
                color=(80, 140, 255),
                dimensions=_carriage_dims(1.04),
                opacity=0.3,
                **NO_SHADOW,
                position=(0.0, y, 0.0),
            )
            carriage = scene.add_box(
                f"/axis{axis}/carriage",
                color=tuple(int(c) for c in GREY),
                dimensions=_carriage_dims(1.0),
                **NO_SHADOW,
                position=(0.0, y, 0.0),
            )
            label = scene.add_label(
                f"/axis{axis}/readout",
                f"axis {axis}",
                position=((a_lo - 0.5 * CARRIAGE_MM[0]) * MM, y + READOUT_OFFSET_MM * MM, 0.0),
                anchor="bottom-left",
                font_screen_scale=READOUT_FONT_SCALE,
            )
            for name, x, value in (("min", a_lo, a_lo), ("max", a_hi, a_hi)):
                # The soft limit's value in front of its stop: where the carriage's centre stops.
                scene.add_label(
                    f"/axis{axis}/limit_{name}",
                    limit_text(value),
                    position=(x * MM, y - LIMIT_LABEL_OFFSET_MM * MM, 0.0),
                    anchor="top-center",
                    font_screen_scale=LIMIT_FONT_SCALE,
                )
            self.stages.append(StageNodes(carriage, ghost, label))
        # From the front, above: the machine fills the part of the view the controls leave free.
        width_mm = span_mm + CARRIAGE_MM[0] + 2 * FRAME_MARGIN_MM
        distance_mm = framing_distance_mm(width_mm)
        # Panned (not turned) right, so that the machine shows left of the view's centre.
        aim_x_mm = centre_mm + SHIFT_OF_VIEW_HEIGHT * distance_mm * 2 * np.tan(FOV_RAD / 2)
        aim_mm = (aim_x_mm, 0.0, 0.0)
        eye_mm = (aim_x_mm, -distance_mm * np.cos(ELEVATION_RAD), distance_mm * np.sin(ELEVATION_RAD))
        camera = viser_server.initial_camera
        camera.fov = float(FOV_RAD)
        camera.position = tuple(v * MM for v in eye_mm)
        camera.look_at = tuple(v * MM for v in aim_mm)

    def update(
        self,
        measured_mm: FloatArray,
        desired_mm: FloatArray,
        tracking_mm: FloatArray,
        sync_mm: FloatArray,
        share_of_limit: FloatArray,
        armed: bool,
        readouts: bool = True,
    ) -> None:
        """Move carriages and ghosts, recolour, and (with ``readouts``) rewrite the readout labels;
        call inside ``server.atomic()``.  Readouts change text, which the browser lays out again
        glyph by glyph: the publisher rewrites them less often than it moves the carriages."""
        for axis, nodes in enumerate(self.stages):
            y = float(self._y_mm[axis]) * MM
            x = float(measured_mm[axis])
            xd = float(desired_mm[axis])
            # Unchanged positions, colours and texts are not resent: each message makes every
            # client draw a frame, and a frame costs tens of ms without a GPU.
            if np.isfinite(x) and moved(nodes.shown_mm, x):
                nodes.carriage.position = (x * MM, y, 0.0)
                nodes.shown_mm = x
            if np.isfinite(xd) and moved(nodes.ghost_mm, xd):
                nodes.ghost.position = (xd * MM, y, 0.0)
                nodes.ghost_mm = xd
            colour = following_colour(float(share_of_limit[axis]), armed)
            if colour != nodes.colour:  # unchanged props are not resent
                nodes.carriage.color = colour
                nodes.colour = colour
            if not readouts:
                continue
            text = (
                f"axis {axis}   x {x:.3f} mm\n"
                f"e {1e3 * float(tracking_mm[axis]):+.1f} µm   es {1e3 * float(sync_mm[axis]):+.1f} µm"
            )
            if text != nodes.text:
                nodes.label.text = text
                nodes.text = text


def _carriage_dims(scale: float) -> tuple[float, float, float]:
    return (CARRIAGE_MM[0] * MM * scale, CARRIAGE_MM[1] * MM * scale, CARRIAGE_MM[2] * MM * scale)
