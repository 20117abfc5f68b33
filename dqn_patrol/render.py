"""Drawing a patrol: the route of Figure 9 as a PNG, and the greedy patrol step by step as an animated GIF.

Both use matplotlib's Agg canvas directly (no pyplot, so no global backend is switched and no figure is left
open), lay the figure out from the map's aspect (a title wrapped to the figure's width above the grid, the
legend below it, neither over the grid), and write atomically: a temporary file beside ``out``, then a rename.
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.patrol import PatrolFrame, PatrolResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.text import Text

FREE, OBSTACLE, BLOCKED = (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), (0.15, 0.35, 0.9)
TARGET, CURRENT, PATH, START, ROBOT = "gold", "darkorange", "tab:red", "red", "limegreen"
CELL_IN = 0.2  # inches per grid cell, for maps up to MAX_SIDE_IN / CELL_IN cells along their longer side
MAX_SIDE_IN = 8.0  # the grid's longer side, in inches, at most
MIN_WIDTH_IN = 4.0  # room for the title and the legend beside a narrow map
MARGIN_IN, GAP_IN = 0.12, 0.1
TITLE_PT, CAPTION_PT, LEGEND_PT = 11.0, 10.0, 9.0
ROUTE_DPI, GIF_DPI = 100, 72
MAX_FRAMES = 300  # a longer patrol's GIF shows this many of its steps, evenly spaced (first and last kept)


def draw_route(env: PatrolRingEnv, result: PatrolResult, out: Path, title: str = "") -> None:
    """Figure 9: obstacles black, blocked cells blue, targets yellow, start S red, the path as a red line."""
    fig = route_figure(env, result, title)
    _write_atomic(Path(out), ".png", lambda tmp: fig.savefig(tmp, format="png", dpi=ROUTE_DPI))


def route_figure(env: PatrolRingEnv, result: PatrolResult, title: str = "") -> Figure:
    """The figure :func:`draw_route` writes; its title ends with the patrol's outcome and length."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    verdict = "loop completed" if result.completed else f"stopped: {result.reason}"
    handles = [
        Patch(facecolor=OBSTACLE, edgecolor="0.5", label="obstacle"),
        Patch(facecolor=BLOCKED, edgecolor="0.5", label="blocked cell"),
        _marker("o", TARGET, "target"),
        _marker("o", START, "start S"),
        Line2D([], [], color=PATH, lw=2, label="path"),
    ]
    fig, ax, _ = _layout(env.pmap.grid.shape, f"{title} {verdict}, {result.steps} steps".strip(), handles, ROUTE_DPI)
    cell_pt = _cell_points(fig, ax)
    ax.imshow(_image(env.pmap.grid, result.blocked), interpolation="nearest")
    targets = np.array([env.route.cells[t] for t in env.route.targets])
    ax.scatter(targets[:, 1], targets[:, 0], s=(0.6 * cell_pt) ** 2, c=TARGET, edgecolors="k", linewidths=0.6, zorder=3)
    path = np.array(result.path)
    ax.plot(path[:, 1], path[:, 0], "-", color=PATH, lw=max(1.0, 0.15 * cell_pt), zorder=4)
    _draw_start(ax, env.pmap.start, cell_pt)
    return fig


def write_gif(env: PatrolRingEnv, frames: Sequence[PatrolFrame], out: Path, title: str = "", fps: int = 8) -> None:
    """An animated GIF of a recorded patrol (``greedy_patrol(env, policy, record=True).frames``), a frame a step.

    Each frame shows the grid and its obstacles, the cells blocked so far (blue), the current target (orange
    star), the targets still to reach (yellow) and those reached (hollow), the path so far, the robot (green)
    and the caption ``step k, segment s/N``. A patrol of more than :data:`MAX_FRAMES` steps is subsampled to
    that many frames, evenly spaced, keeping the first and the last; the path is drawn in full either way.

    One figure is reused and only its changing artists are updated: a 30x30 patrol of ~200 steps takes a few
    seconds. Raises :class:`ValueError` for an empty ``frames`` (a patrol run without ``record=True``).
    """
    if not frames:
        raise ValueError("write_gif: no frames to draw; record them with greedy_patrol(env, policy, record=True)")
    if fps < 1:
        raise ValueError(f"write_gif: fps={fps} must be >= 1")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(facecolor=OBSTACLE, edgecolor="0.5", label="obstacle"),
        Patch(facecolor=BLOCKED, edgecolor="0.5", label="blocked cell"),
        _marker("*", CURRENT, "current target", size=11),
        _marker("o", TARGET, "target ahead"),
        _marker("o", "none", "target reached"),
        _marker("o", START, "start S"),
        Line2D([], [], color=PATH, lw=2, label="path"),
        _marker("o", ROBOT, "robot"),
    ]
    n_seg = env.num_segments
    widest = f"step {len(frames) - 1}, segment {n_seg}/{n_seg}"
    fig, ax, caption = _layout(env.pmap.grid.shape, title, handles, GIF_DPI, caption=widest)
    assert caption is not None
    cell_pt = _cell_points(fig, ax)
    grid = env.pmap.grid
    image = ax.imshow(_image(grid, frames[0].blocked), interpolation="nearest")
    targets = np.array([(c, r) for r, c in (env.route.cells[t] for t in env.route.targets)], dtype=float)
    size = (0.6 * cell_pt) ** 2
    reached = ax.scatter([], [], s=size, facecolors="none", edgecolors="0.35", linewidths=0.8, zorder=3)
    ahead = ax.scatter([], [], s=size, c=TARGET, edgecolors="k", linewidths=0.6, zorder=3)
    (path_line,) = ax.plot([], [], "-", color=PATH, lw=max(1.0, 0.15 * cell_pt), zorder=4)
    _draw_start(ax, env.pmap.start, cell_pt)
    (current,) = ax.plot([], [], "*", ms=1.1 * cell_pt, mfc=CURRENT, mec="k", mew=0.6, zorder=6)
    (robot,) = ax.plot([], [], "o", ms=0.75 * cell_pt, mfc=ROBOT, mec="k", mew=0.8, zorder=7)
    cells = np.array([f.cell for f in frames], dtype=float)
    moving = [reached, ahead, path_line, current, robot, caption]
    backdrop = _Backdrop(fig, ax, moving)
    writer = _gif_writer(fps)

    def render(tmp: Path) -> None:
        shown = None
        with writer.saving(fig, str(tmp), GIF_DPI):
            for i in _frame_indices(len(frames)):
                f = frames[i]
                if f.blocked != shown:  # the first frame, and when a target has been reached
                    image.set_data(_image(grid, f.blocked))
                    backdrop.capture()
                    shown = f.blocked
                reached.set_offsets(targets[: f.segment])
                ahead.set_offsets(targets[f.segment + 1 :])
                current.set_data([f.target[1]], [f.target[0]])
                path_line.set_data(cells[: i + 1, 1], cells[: i + 1, 0])
                robot.set_data([f.cell[1]], [f.cell[0]])
                caption.set_text(f"step {i}, segment {f.segment + 1}/{n_seg}")
                writer.grab_frame()

    _write_atomic(Path(out), ".gif", render)


class _Backdrop:
    """What stays put between frames (grid, title, legend, ...), drawn once and then pasted as pixels.

    A GIF frame is a full draw of the figure, and the legend and texts alone take most of one; :meth:`capture`
    draws the still artists once, keeps the pixels and hides those artists, so a frame pastes the pixels and
    draws the ``moving`` artists only. Call it again after changing a still artist (the grid image).
    """

    def __init__(self, fig: Figure, ax: Axes, moving: list[Any]) -> None:
        from matplotlib.artist import Artist

        class Pixels(Artist):
            pixels = np.zeros((0, 0, 4), dtype=np.uint8)  # bottom row first, as the renderer takes them

            def draw(self, renderer: Any) -> None:
                if self.get_visible():
                    gc = renderer.new_gc()
                    renderer.draw_image(gc, 0, 0, self.pixels)
                    gc.restore()

        self.fig, self.moving = fig, moving
        keep = {id(a) for a in moving}
        self.still = [a for a in (*fig.get_children(), *ax.get_children()) if id(a) not in keep and a is not ax]
        self.paste = Pixels()
        self.paste.set_zorder(-1)  # under the axes, whose own background is hidden with the still artists
        self.paste.set_visible(False)
        fig.add_artist(self.paste)

    def capture(self) -> None:
        self._show(still=True)
        self.fig.canvas.draw()
        self.paste.pixels = np.ascontiguousarray(np.asarray(self.fig.canvas.buffer_rgba())[::-1])  # type: ignore[attr-defined]
        self._show(still=False)

    def _show(self, still: bool) -> None:
        for a in self.still:
            a.set_visible(still)
        for a in self.moving:
            a.set_visible(not still)
        self.paste.set_visible(not still)


def _gif_writer(fps: int) -> Any:
    """matplotlib's PillowWriter, each frame reduced to 256 colours as it is grabbed, by Pillow's fast octree.

    PillowWriter hands Pillow RGB frames, which the GIF encoder quantizes by median cut: that took most of the
    time of a frame. The frames are kept in this subclass's own list (no private attribute of PillowWriter).
    """
    from io import BytesIO

    from matplotlib.animation import PillowWriter
    from PIL import Image

    class GifWriter(PillowWriter):
        def setup(self, fig: Any, outfile: Any, dpi: float | None = None) -> None:
            super().setup(fig, outfile, dpi=dpi)
            self.images: list[Image.Image] = []

        def grab_frame(self, **savefig_kwargs: Any) -> None:
            buf = BytesIO()
            self.fig.savefig(buf, **{**savefig_kwargs, "format": "rgba", "dpi": self.dpi})
            rgba = Image.frombuffer("RGBA", self.frame_size, buf.getvalue(), "raw", "RGBA", 0, 1)
            self.images.append(rgba.convert("RGB").quantize(256, method=Image.Quantize.FASTOCTREE))

        def finish(self) -> None:
            if not self.images:  # a failure before the first frame: nothing to write, let that error through
                return
            first, *rest = self.images
            first.save(self.outfile, format="GIF", save_all=True, append_images=rest, duration=1000 // self.fps, loop=0)

    return GifWriter(fps=fps)


# ------------------------------------------------------------------------------------------------ layout


def _layout(
    shape: tuple[int, ...], title: str, handles: list[Any], dpi: int, caption: str | None = None
) -> tuple[Figure, Axes, Text | None]:
    """A figure sized from the map: the wrapped title (and a caption line) on top, the grid, the legend below.

    The title, caption and legend are measured, not guessed, so none is clipped and none overlaps the grid,
    whatever the map's aspect. ``caption`` is the widest text the caption will show; the caption is returned.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    h, w = shape[0], shape[1]
    cell = min(CELL_IN, MAX_SIDE_IN / max(h, w))
    map_w, map_h = w * cell, h * cell
    fig_w = _whole_pixels(max(map_w + 2 * MARGIN_IN, MIN_WIDTH_IN), dpi)
    room = fig_w - 2 * MARGIN_IN
    fig = Figure(figsize=(fig_w, 1.0), dpi=dpi)
    FigureCanvasAgg(fig)
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]

    def inches(artist: Any) -> tuple[float, float]:
        box = artist.get_window_extent(renderer)
        return box.width / dpi, box.height / dpi

    header = fig.text(0.5, 1.0, "", ha="center", va="top", fontsize=TITLE_PT)
    width = max(10, int(room * 72 / (0.6 * TITLE_PT)))  # characters per line: a first guess, then measured
    while True:
        header.set_text(textwrap.fill(title, width))
        if inches(header)[0] <= room or width <= 10:
            break
        width -= 4
    title_h = inches(header)[1] if title else 0.0
    cap = None
    if caption is not None:
        cap = fig.text(0.5, 1.0, caption, ha="center", va="top", fontsize=CAPTION_PT)
        cap_h = inches(cap)[1]
    ncol = len(handles)
    while True:
        legend = fig.legend(
            handles=handles, loc="lower center", ncol=ncol, frameon=False, fontsize=LEGEND_PT, columnspacing=1.2
        )
        if inches(legend)[0] <= room or ncol == 1:
            break
        legend.remove()
        ncol -= 1
    legend_h = inches(legend)[1]

    top = MARGIN_IN + (title_h + GAP_IN if title else 0.0) + (cap_h + GAP_IN if cap is not None else 0.0)
    fig_h = _whole_pixels(top + map_h + GAP_IN + legend_h + MARGIN_IN, dpi)
    fig.set_size_inches(fig_w, fig_h)
    header.set_y(1 - MARGIN_IN / fig_h)
    if cap is not None:
        cap.set_y(1 - (top - cap_h - GAP_IN) / fig_h)
    legend.set_bbox_to_anchor((0.5, MARGIN_IN / fig_h), transform=fig.transFigure)
    bottom = (MARGIN_IN + legend_h + GAP_IN) / fig_h
    ax = fig.add_axes(((1 - map_w / fig_w) / 2, bottom, map_w / fig_w, map_h / fig_h))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if cell * dpi >= 6:  # cell borders, where a cell is big enough to show them
        xs, ys = np.arange(w + 1) - 0.5, np.arange(h + 1) - 0.5
        lines = [((x, -0.5), (x, h - 0.5)) for x in xs] + [((-0.5, y), (w - 0.5, y)) for y in ys]
        ax.add_collection(LineCollection(lines, colors="0.85", linewidths=0.4, zorder=2))
    return fig, ax, cap


def _whole_pixels(size_in: float, dpi: int) -> float:
    """A size in inches that is a whole number of pixels (a GIF frame's size must be exact)."""
    return round(size_in * dpi) / dpi


def _cell_points(fig: Figure, ax: Axes) -> float:
    """One grid cell's side in points, for marker sizes: at least 8, so markers stay visible on a big map."""
    side = ax.get_position().width * fig.get_size_inches()[0] * 72 / (ax.get_xlim()[1] - ax.get_xlim()[0])
    return max(8.0, float(side))


def _image(grid: np.ndarray, blocked: Sequence[tuple[int, int]]) -> np.ndarray:
    img = np.empty((*grid.shape, 3))
    img[...] = FREE
    img[grid == 1] = OBSTACLE
    for r, c in blocked:
        img[r, c] = BLOCKED
    return img


def _marker(marker: str, face: str, label: str, size: float = 8) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([], [], marker=marker, ms=size, mfc=face, mec="k", ls="none", label=label)


def _draw_start(ax: Axes, start: tuple[int, int], cell_pt: float) -> None:
    r, c = start
    ax.scatter([c], [r], s=(0.8 * cell_pt) ** 2, c=START, edgecolors="k", linewidths=0.6, zorder=5)
    ax.text(c, r, "S", ha="center", va="center", color="white", weight="bold", fontsize=0.55 * cell_pt, zorder=5)


def _frame_indices(n: int) -> list[int]:
    if n <= MAX_FRAMES:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, MAX_FRAMES).round()})


def _write_atomic(out: Path, suffix: str, write: Callable[[Path], None]) -> None:
    """``write`` a temporary file beside ``out``, then rename it to ``out``; the temporary file never stays."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp{suffix}")  # the suffix tells the writer the format
    try:
        write(tmp)
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_episode_gif(
    env_id: str, act: Callable[[np.ndarray], np.ndarray], seed: int, out: Path, fps: int = 30
) -> None:
    """A GIF of one greedy episode of the Gymnasium env ``env_id`` from ``reset(seed=seed)``, drawn by the env's own
    ``rgb_array`` rendering (classic control needs pygame); at most :data:`MAX_FRAMES` frames, evenly spaced."""
    import gymnasium
    from PIL import Image

    from dqn_patrol.env.checks import SettingError
    from dqn_patrol.env.gym_rows import flat, make_gym, missing

    env = make_gym(env_id, render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=seed)
        frames = [env.render()]
        done = False
        while not done:
            a = int(act(flat(obs)[None])[0])
            obs, _, terminated, truncated, _ = env.step(int(env.action_space.start) + a)
            frames.append(env.render())
            done = terminated or truncated
    except gymnasium.error.DependencyNotInstalled as err:
        raise SettingError(f"--gif: {env_id} cannot render here: {missing(err)}") from None
    finally:
        env.close()
    if frames[0] is None:
        raise SettingError(f"--gif: {env_id} renders no rgb_array frames")
    images = [
        Image.fromarray(frames[i]).quantize(256, method=Image.Quantize.FASTOCTREE) for i in _frame_indices(len(frames))
    ]
    first_image, *rest = images
    _write_atomic(
        out,
        ".gif",
        lambda tmp: first_image.save(
            tmp, format="GIF", save_all=True, append_images=rest, duration=1000 // fps, loop=0
        ),
    )
