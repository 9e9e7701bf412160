"""Drawing of the scene with pygame, in the style of the paper's Fig. 10.

What is drawn, back to front:

- the environment cells, shaded by their true state (0 white, ``V - 1``
  black, grey in between), with thin outlines;
- green lines between robots linked in the communication graph;
- each robot's sensor footprint, a dashed red circle of its sensor radius;
- the robots, grey discs, each holding a miniature of the cell map shaded by
  that robot's belief (``P(X_m = 1)``, or the mean value over ``V - 1``), so
  one sees at a glance how consensus spreads what the team has learned;
- failed robots as a faded disc with a grey cross;
- the text ``step k   entropy 7.31 bits`` at the top left.

The world-to-screen transform keeps the arena's aspect ratio: the image is
``size`` pixels wide and ``size * height / width`` pixels high, with y up on
screen (the transform flips y itself; no pygame or pymunk global is touched).
``"rgb_array"`` draws on an off-screen ``pygame.Surface`` and needs no display;
``"human"`` opens a window (headless with ``SDL_VIDEODRIVER=dummy``); pygame has a single
display, so several ``"human"`` renderers share one window, each drawing its frames in turn,
and closing one leaves the others drawing (the display is quit when the last one closes).
pygame is imported lazily, so the rest of the package works without it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Renderer"]

_BACKGROUND = (255, 255, 255)
_OUTLINE = (150, 150, 150)
_LINK = (0, 170, 0)
_SENSOR = (220, 0, 0)
_ROBOT = (185, 185, 185)
_ROBOT_EDGE = (40, 40, 40)
_FAILED = (200, 200, 200)
_FAILED_CROSS = (110, 110, 110)
_TEXT = (20, 20, 140)
_DASH_PIXELS = 6.0  # length of one dash (and of one gap) of a sensor circle
# pygame has one display: the "human" renderers share it, and the last one to close quits it
_open_windows = 0


def _import_pygame():
    """Import pygame, or raise ``DependencyNotInstalled`` with how to install it."""
    try:
        import pygame
    except ImportError as error:
        message = (
            "pygame is not installed, run `pip install pygame` "
            '(or `pip install "gymnasium[classic-control]"`) to render'
        )
        try:
            from gymnasium.error import DependencyNotInstalled
        except ImportError:
            raise ImportError(message) from error
        raise DependencyNotInstalled(message) from error
    return pygame


def _checked_polygons(polygons) -> list:
    """The cells as float64 ``(k >= 3, 2)`` arrays, ``ValueError`` for any other shape."""
    out = [np.asarray(p, dtype=np.float64) for p in polygons]
    for k, polygon in enumerate(out):
        if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
            raise ValueError(f"polygons[{k}] must have shape (k >= 3, 2), got {polygon.shape}")
    return out


def _shade(values) -> np.ndarray:
    """Map values in [0, 1] to grey levels, 0 white and 1 black: (n, 3) int."""
    level = np.rint(255.0 * (1.0 - np.clip(values, 0.0, 1.0))).astype(int)
    return np.repeat(level[:, None], 3, axis=1)


class Renderer:
    """Draw cells, beliefs, sensors, links and robots (paper Fig. 10) with pygame.

    Parameters
    ----------
    polygons : list of (k, 2) float arrays
        The environment cells' vertices in world coordinates (metres).
    arena : ((float, float), (float, float))
        World bounds shown, ``((x_min, y_min), (x_max, y_max))``.
    render_mode : {"rgb_array", "human"}
        ``"rgb_array"``: :meth:`draw` returns the image; ``"human"``: it shows
        the image in a window and waits for the next frame at ``fps``.
    size : int
        Image width in pixels; the height follows the arena's aspect ratio.
    fps : float
        Frames per second in ``"human"`` mode.
    n_values : int
        Number of values ``V`` of a cell's state, ``>= 2``: the shade of a true
        state ``x`` is ``x / (V - 1)``.
    robot_radius : float, optional
        Radius of a robot's disc in pixels (default ``0.04 * size``, at least 8).

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    scale : float
        Pixels per metre.
    """

    def __init__(
        self,
        polygons,
        arena,
        render_mode="rgb_array",
        size=640,
        fps=4,
        *,
        n_values=2,
        robot_radius=None,
    ):
        if render_mode not in ("rgb_array", "human"):
            raise ValueError(f"render_mode must be 'rgb_array' or 'human', got {render_mode!r}")
        arena = np.array(arena, dtype=np.float64)
        if arena.shape != (2, 2) or not np.all(arena[0] < arena[1]):
            raise ValueError(
                f"arena must be ((x_min, y_min), (x_max, y_max)), got {arena.tolist()}"
            )
        if int(size) != size or size < 16:
            raise ValueError(f"size must be an integer >= 16, got {size}")
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        if int(n_values) != n_values or n_values < 2:
            raise ValueError(f"n_values must be an integer >= 2, got {n_values}")
        self.polygons = _checked_polygons(polygons)
        self.arena = arena
        self.render_mode = render_mode
        self.fps = fps
        self.n_values = int(n_values)
        extent = arena[1] - arena[0]
        self.width = int(size)
        self.scale = self.width / extent[0]  # pixels per metre, same on both axes
        self.height = max(1, int(round(extent[1] * self.scale)))
        if robot_radius is None:
            robot_radius = max(8.0, 0.04 * self.width)
        self.robot_radius = float(robot_radius)

        self._cells_screen = [self.world_to_screen(p) for p in self.polygons]
        self._miniature = None  # (columns, rows) cell index of each miniature pixel
        self._pygame = None
        self._canvas = None
        self._window = None
        self._clock = None
        self._font = None
        self._closed = False

    def world_to_screen(self, points) -> np.ndarray:
        """Convert world coordinates to pixel coordinates (y up on screen).

        Parameters
        ----------
        points : (n, 2) float64
            World coordinates in metres.

        Returns
        -------
        pixels : (n, 2) float64
            Pixel column and row; the arena's top-left corner is ``(0, 0)``.
        """
        points = np.asarray(points, dtype=np.float64)
        x = (points[..., 0] - self.arena[0, 0]) * self.scale
        y = (self.arena[1, 1] - points[..., 1]) * self.scale  # flip y
        return np.stack([x, y], axis=-1)

    def set_polygons(self, polygons) -> None:
        """Draw new cells from the next frame on (a world whose partition is redrawn at reset).

        Parameters
        ----------
        polygons : list of (k, 2) float arrays
            As many cells as before.
        """
        polygons = _checked_polygons(polygons)
        if len(polygons) != len(self.polygons):
            raise ValueError(f"polygons: {len(self.polygons)} cells expected, got {len(polygons)}")
        self.polygons = polygons
        self._cells_screen = [self.world_to_screen(p) for p in self.polygons]
        if self._pygame is not None:
            self._miniature = self._miniature_index(self._pygame)

    def draw(
        self,
        *,
        truth,
        positions,
        marginals,
        sensor_radii,
        adjacency,
        active,
        step,
        entropy_bits,
    ) -> np.ndarray | None:
        """Draw one frame.

        Parameters
        ----------
        truth : (n_cells,) int
            True state of every cell, values in ``0 .. n_values - 1``.
        positions : (n_robots, 2) float64
            Robot configurations in metres.
        marginals : (n_robots, n_cells) float64
            Each robot's belief of each cell in [0, 1], ``P(X_m = 1)`` (or the
            mean value over ``V - 1``), shown inside the robot's disc.
        sensor_radii : (n_robots,) float64
            Sensor footprint radii in metres (dashed red circles).
        adjacency : (n_robots, n_robots) 0/1
            Communication links (green lines).
        active : (n_robots,) bool
            False for failed robots (drawn faded, with a cross).
        step : int
            Step counter shown in the text.
        entropy_bits : float
            Entropy shown in the text, in bits.

        Returns
        -------
        image : (height, width, 3) uint8 or None
            A fresh array in ``"rgb_array"`` mode, None in ``"human"`` mode.
        """
        if self._closed:
            raise RuntimeError("draw() called after close()")
        n_cells = len(self.polygons)
        truth = np.asarray(truth)
        positions = np.asarray(positions, dtype=np.float64)
        n_robots = len(positions)
        marginals = np.asarray(marginals, dtype=np.float64)
        sensor_radii = np.asarray(sensor_radii, dtype=np.float64)
        adjacency = np.asarray(adjacency)
        active = np.asarray(active, dtype=bool)
        expected = {
            "truth": (truth, (n_cells,)),
            "positions": (positions, (n_robots, 2)),
            "marginals": (marginals, (n_robots, n_cells)),
            "sensor_radii": (sensor_radii, (n_robots,)),
            "adjacency": (adjacency, (n_robots, n_robots)),
            "active": (active, (n_robots,)),
        }
        for name, (value, shape) in expected.items():
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {value.shape}")

        pygame = self._setup()
        canvas = self._canvas
        canvas.fill(_BACKGROUND)
        self._draw_cells(canvas, _shade(truth / (self.n_values - 1)))
        centres = self.world_to_screen(positions)
        self._draw_links(canvas, centres, adjacency, active)
        for i in np.flatnonzero(active):
            self._dashed_circle(canvas, centres[i], sensor_radii[i] * self.scale)
        for i in range(n_robots):
            if active[i]:
                self._draw_robot(canvas, centres[i], marginals[i])
            else:
                self._draw_failed(canvas, centres[i])
        self._draw_text(canvas, f"step {int(step)}   entropy {entropy_bits:.2f} bits")

        if self.render_mode == "human":
            pygame.event.pump()
            self._window = pygame.display.get_surface()
            if self._window is None or self._window.get_size() != (self.width, self.height):
                self._window = pygame.display.set_mode((self.width, self.height))
            self._window.blit(canvas, (0, 0))
            pygame.display.flip()
            self._clock.tick(self.fps)
            return None
        pixels = pygame.surfarray.array3d(canvas)  # (width, height, 3) copy
        return np.ascontiguousarray(np.transpose(pixels, (1, 0, 2)), dtype=np.uint8)

    def close(self) -> None:
        """Close the window (``"human"``) and release pygame resources; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._window is not None:
            global _open_windows
            _open_windows -= 1
            if _open_windows == 0:
                self._pygame.display.quit()  # no other renderer is using the display
        self._window = None
        self._canvas = None
        self._clock = None
        self._font = None

    def _setup(self):
        """Import pygame and create the canvas (and window) on first use."""
        if self._pygame is not None:
            return self._pygame
        pygame = _import_pygame()
        if self.render_mode == "human":
            global _open_windows
            pygame.display.init()
            pygame.display.set_caption("infogather")
            self._window = pygame.display.set_mode((self.width, self.height))
            self._clock = pygame.time.Clock()
            _open_windows += 1
        self._canvas = pygame.Surface((self.width, self.height))
        self._miniature = self._miniature_index(pygame)
        try:
            pygame.font.init()
            self._font = pygame.font.Font(None, max(12, int(0.03 * self.width)))
        except (
            ImportError,
            NotImplementedError,
            RuntimeError,
            OSError,
            AttributeError,
        ):
            self._font = None  # no font support: frames without text
        self._pygame = pygame
        return pygame

    def _miniature_index(self, pygame):
        """Rasterise the cell map once into the miniature's pixels.

        The map's bounding box is scaled so that its diagonal spans 95 % of
        the robot's disc, keeping the map's aspect ratio (and y up).

        Returns
        -------
        index : (columns, rows) intp
            Cell index of every pixel of the miniature, in pygame's (x, y)
            order, ``n_cells`` where no cell is (the robot's grey shows).
        """
        n_cells = len(self.polygons)
        if n_cells == 0:
            return np.zeros((1, 1), dtype=np.intp)
        vertices = np.concatenate(self.polygons)
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        extent = np.maximum(high - low, 1e-12)
        per_metre = 0.95 * 2.0 * self.robot_radius / float(np.hypot(*extent))
        columns, rows = np.maximum(np.floor(extent * per_metre).astype(int), 1)
        surface = pygame.Surface((int(columns), int(rows)))
        surface.fill((255, 255, 255))
        for k, polygon in enumerate(self.polygons):
            x = (polygon[:, 0] - low[0]) * per_metre
            y = (high[1] - polygon[:, 1]) * per_metre  # flip y
            code = (k & 255, (k >> 8) & 255, (k >> 16) & 255)  # the index as a colour
            pygame.draw.polygon(surface, code, np.stack([x, y], axis=1).tolist())
        rgb = pygame.surfarray.array3d(surface).astype(np.intp)
        decoded = rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2]
        return np.where(decoded == 0xFFFFFF, n_cells, decoded)

    def _draw_cells(self, canvas, colours):
        """Fill every cell with its colour and draw its outline."""
        pygame = self._pygame
        for polygon, colour in zip(self._cells_screen, colours.tolist(), strict=True):
            pygame.draw.polygon(canvas, colour, polygon.tolist())
        for polygon in self._cells_screen:
            pygame.draw.polygon(canvas, _OUTLINE, polygon.tolist(), width=1)

    def _draw_links(self, canvas, centres, adjacency, active):
        """Draw a green line for every link between two active robots."""
        pygame = self._pygame
        linked = (adjacency != 0) & active[:, None] & active[None, :]
        for i, j in zip(*np.nonzero(np.triu(linked, k=1)), strict=True):
            pygame.draw.line(canvas, _LINK, centres[i].tolist(), centres[j].tolist(), 2)

    def _dashed_circle(self, canvas, centre, radius):
        """Draw a dashed red circle of ``radius`` pixels from line segments."""
        if not radius > 0:
            return
        pygame = self._pygame
        n_dashes = max(4, int(np.pi * radius / _DASH_PIXELS))
        points_per_dash = 4
        # dash k covers angles [2k, 2k + 1] * step; gaps in between
        step = np.pi / n_dashes
        start = 2.0 * step * np.arange(n_dashes)
        angles = start[:, None] + np.linspace(0.0, step, points_per_dash)[None, :]
        x = centre[0] + radius * np.cos(angles)
        y = centre[1] + radius * np.sin(angles)
        for dash in np.stack([x, y], axis=-1).tolist():
            pygame.draw.lines(canvas, _SENSOR, False, dash, 2)

    def _draw_robot(self, canvas, centre, belief):
        """Draw a grey disc holding a miniature of the map shaded by ``belief``."""
        pygame = self._pygame
        radius = self.robot_radius
        pygame.draw.circle(canvas, _ROBOT, centre.tolist(), radius)
        palette = np.vstack([_shade(belief), _ROBOT]).astype(np.uint8)
        miniature = pygame.surfarray.make_surface(palette[self._miniature])
        corner = centre - 0.5 * np.array(self._miniature.shape)
        canvas.blit(miniature, corner.round().tolist())
        pygame.draw.circle(canvas, _ROBOT_EDGE, centre.tolist(), radius, width=2)

    def _draw_failed(self, canvas, centre):
        """Draw a failed robot: a faded disc with a grey cross."""
        pygame = self._pygame
        radius = self.robot_radius
        pygame.draw.circle(canvas, _FAILED, centre.tolist(), radius)
        arm = 0.7 * radius
        for sign in (1.0, -1.0):
            a = (centre + np.array([-arm, -sign * arm])).tolist()
            b = (centre + np.array([arm, sign * arm])).tolist()
            pygame.draw.line(canvas, _FAILED_CROSS, a, b, 3)

    def _draw_text(self, canvas, text):
        """Write ``text`` at the top left, if fonts are available."""
        if self._font is None:
            return
        label = self._font.render(text, True, _TEXT, _BACKGROUND)
        canvas.blit(label, (6, 4))
