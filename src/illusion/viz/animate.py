"""An animation of a run: the scene of Fig. 1a stage by stage.

Each frame shows the paths so far, the true position ``omega^r_k`` with the circles of its
true distances (dotted), and the I-state ``iota^r_k`` with the circles of the trilateration the
receiver computes from what it measures (dashed). A GIF is always written (with Pillow, which
comes with matplotlib); an MP4 too when ``ffmpeg`` is on the PATH.

When a gate caught the producer, the frame of that stage shows the gate and the preimage it
rejected, as the run's figure does (:func:`illusion.viz.plots.rejection`).

For a run whose I-states are beliefs beyond points (a run just simulated, which carries its
I-state values), each frame shows the current stage's: the ``1 - alpha`` credible ellipse of a
Gaussian I-state, the outlines of a set (:func:`illusion.viz.plots.belief_of`).

Circles are drawn for the first :data:`illusion.viz.plots.MAX_DRAWN_TOWERS` towers only.

Frames are drawn by blitting: the towers, goals, axes and legend are rendered once, and each
frame redraws only the paths, points, circles and title over that background. Long runs are
subsampled to at most ``max_frames`` frames, so an animation takes a second or two.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse, PathPatch, Rectangle
from matplotlib.path import Path as Outline

from illusion.io import naming
from illusion.run import Run
from illusion.viz.plots import (
    COLOURS,
    MAX_DRAWN_TOWERS,
    REFERENCE_STYLE,
    REJECTED_STYLE,
    CredibleEllipse,
    Rejection,
    SetOutline,
    _belief_handles,
    _draw_towers_and_goals,
    _limits,
    _map_axes,
    _outside_handle,
    belief_kinds,
    belief_of,
    belief_rows,
    belief_window,
    draw_towers_outside,
    finite_rows,
    literal,
    plain_text,
    reference_of,
    rejection,
    sensor_of,
)
from illusion.world.sensing import received_intensity

#: Frames per second of the animation.
FPS = 8
#: At most this many stages are drawn (evenly spread, always the first and the last).
MAX_FRAMES = 120
#: Resolution: 5.6 x 5.8 inches at 80 dpi is 448 x 464 pixels (even, as H.264 wants).
DPI = 80
#: The last frame is shown this many seconds before a GIF loops.
HOLD_SECONDS = 1.5


def frame_rows(rows: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Row indices to draw: all of ``0 .. rows - 1`` or ``max_frames`` of them, evenly spread."""
    if rows <= max_frames:
        return np.arange(rows)
    return np.unique(np.round(np.linspace(0, rows - 1, max(max_frames, 2))).astype(int))


def _draw_caught(ax, caught: Rejection) -> list:
    """The gate that caught the producer (a box) and the preimage it rejected (a cross),
    hidden but at the stage of the catch; returns both artists."""
    gate = Rectangle(
        caught.low,
        *(caught.high - caught.low),
        fill=False,
        lw=1.6,
        color=COLOURS["gate"],
        label=f"gate {caught.gate}",
    )
    ax.add_patch(gate)
    (rejected,) = ax.plot(*caught.preimage, **REJECTED_STYLE, label="preimage rejected by the gate")
    return [gate, rejected]


def _name(run: Run, n_towers: int) -> str:
    """The run's name as the frames' titles begin, with whose circles are drawn."""
    name = literal(run.name)
    if n_towers > MAX_DRAWN_TOWERS:
        name += f" (circles of towers 1..{MAX_DRAWN_TOWERS} of {n_towers})"
    return name


def _scene(run: Run) -> tuple[Figure, list, Callable[[int], None]]:
    """The animation's figure, its moving artists and ``update(row)`` that moves them.

    The towers and goals stay (:func:`_draw_towers_and_goals`); the paths, dots and circles
    start empty (:func:`_draw_moving`) and the gate and rejected preimage of a catch hidden;
    :func:`_mover` moves them to a row.
    """
    fig = Figure(figsize=(5.6, 5.8), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    sensor = sensor_of(run)
    # Circles of the first MAX_DRAWN_TOWERS towers only (a frame's cost stays bounded).
    drawn = sensor.towers[:MAX_DRAWN_TOWERS]
    caught = rejection(run)
    extra = () if caught is None else (caught.preimage, caught.low, caught.high)
    faint = belief_rows(run)
    (x0, x1), (y0, y1) = (
        belief_window(run, faint, extra=extra) if faint else _limits(run, extra=extra)
    )
    _draw_towers_and_goals(ax, run)
    reference = reference_of(run)
    if reference is not None:  # a tracking run: drawn whole, above the growing paths
        label = r"reference $r_k$"
        ax.plot(*reference.T, **REFERENCE_STYLE, label=label, gid="reference")
    artists = _draw_moving(ax, drawn)
    artists.caught = [] if caught is None else _draw_caught(ax, caught)
    artists.belief = _draw_belief_artists(ax, run)
    _map_axes(ax, adjustable="box")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    outside = draw_towers_outside(ax, sensor.towers, ((x0, x1), (y0, y1)))
    legend = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.12), "ncols": 3, "fontsize": 8}
    if faint or outside:
        handles = ax.get_legend_handles_labels()[0]
        if faint:
            handles.append(_belief_handles(run, faint, strong=True)["belief"])
        if outside:
            handles.append(_outside_handle(outside, len(sensor.towers)))
        legend["handles"] = handles
    ax.legend(**legend, frameon=False)
    rows = run.positions.shape[0]
    name = _name(run, len(sensor.towers))
    # A title of the longest form, so the layout leaves room for every frame's title.
    longest = f"{name}: stage {rows} of {rows}: I-state empty, preimage outside the gate"
    artists.title = ax.set_title(longest, fontsize=9)
    update = _mover(run, sensor, drawn, caught, artists, name)
    moving = [
        *artists.actual,
        *artists.perceived,
        *artists.caught,
        *artists.belief,
        artists.true_path,
        artists.belief_path,
        artists.true_dot,
        artists.belief_dot,
        artists.title,
    ]
    return fig, moving, update


@dataclass
class _Moving:
    """The artists a frame moves: paths and dots of the position and the I-state, the actual
    and perceived circles about the drawn towers, the catch's artists and the title."""

    true_path: Any
    belief_path: Any
    true_dot: Any
    belief_dot: Any
    actual: list[Circle]
    perceived: list[Circle]
    caught: list = field(default_factory=list)
    title: Any = None
    belief: list = field(default_factory=list)


def _draw_moving(ax, drawn: np.ndarray) -> _Moving:
    """The paths and dots of ``omega^r_k`` and ``iota^r_k``, empty, and a circle of each kind
    about each of the ``drawn`` towers (shape ``(m, 2)``), of radius 1 until moved."""
    (true_path,) = ax.plot(
        [], [], "-", color=COLOURS["position"], lw=1.6, label=r"position $\omega^r_k$"
    )
    (belief_path,) = ax.plot(
        [], [], "-", color=COLOURS["istate"], lw=1.6, label=r"I-state $\iota^r_k$"
    )
    (true_dot,) = ax.plot([], [], "o", color=COLOURS["position"], ms=8, mec="white", zorder=7)
    (belief_dot,) = ax.plot([], [], "o", color=COLOURS["istate"], ms=8, mec="white", zorder=7)
    actual = [Circle(t, 1.0, fill=False, ls=":", lw=1.0, color=COLOURS["position"]) for t in drawn]
    perceived = [
        Circle(t, 1.0, fill=False, ls="--", lw=1.3, color=COLOURS["istate"]) for t in drawn
    ]
    for patch in (*actual, *perceived):
        ax.add_patch(patch)
    return _Moving(true_path, belief_path, true_dot, belief_dot, actual, perceived)


#: How the current stage's belief is drawn in a frame (as the scene's strong one).
BELIEF_STYLE: dict[str, Any] = {
    "fc": (*to_rgb(COLOURS["istate"]), 0.12),
    "ec": COLOURS["istate"],
    "lw": 1.5,
    "zorder": 3.5,
}


def _draw_belief_artists(ax, run: Run) -> list:
    """An ellipse (gid ``belief-ellipse``) when some I-state of the run is Gaussian, a patch of
    outlines (gid ``belief-set``) when some is a set, both hidden until moved; ``[]`` for a run
    without such I-states."""
    kinds = belief_kinds(run)
    artists: list = []
    if "ellipse" in kinds:
        ellipse = Ellipse((0.0, 0.0), 0.0, 0.0, visible=False, gid="belief-ellipse", **BELIEF_STYLE)
        artists.append(ax.add_patch(ellipse))
    if "set" in kinds:
        outline = Outline(np.zeros((4, 2)), closed=True)
        patch = PathPatch(outline, visible=False, gid="belief-set", **BELIEF_STYLE)
        artists.append(ax.add_patch(patch))
    return artists


def _move_belief(artists: list, shape: CredibleEllipse | SetOutline | None) -> None:
    """Show ``shape`` (a stage's :func:`~illusion.viz.plots.belief_of`) on its artist, hide the
    others: the ellipse's centre, axes and angle, or the set's rings (exteriors, then holes) as
    one compound path."""
    for artist in artists:
        if artist.get_gid() == "belief-ellipse" and isinstance(shape, CredibleEllipse):
            artist.set_center(shape.centre)
            artist.set_width(shape.width)
            artist.set_height(shape.height)
            artist.set_angle(shape.angle)
            artist.set_visible(True)
        elif artist.get_gid() == "belief-set" and isinstance(shape, SetOutline):
            rings = [
                Outline(np.vstack([r, r[:1]]), closed=True) for r in (*shape.rings, *shape.holes)
            ]
            artist.set_path(Outline.make_compound_path(*rings))
            artist.set_visible(True)
        else:
            artist.set_visible(False)


def _mover(
    run: Run, sensor, drawn: np.ndarray, caught: Rejection | None, artists: _Moving, name: str
) -> Callable[[int], None]:
    """``update(j)``: the artists at row ``j``: the paths up to it, the dots at it, the actual
    circles through the position, the perceived ones of the radii the sensor reads from the
    received intensities, the catch shown at its stage, and the title."""
    towers = sensor.towers
    rows = run.positions.shape[0]
    positions, istates = finite_rows(run.positions), finite_rows(run.istates)

    def update(j: int) -> None:
        artists.true_path.set_data(positions[: j + 1, 0], positions[: j + 1, 1])
        artists.belief_path.set_data(istates[: j + 1, 0], istates[: j + 1, 1])
        position, istate = positions[j], istates[j]
        artists.true_dot.set_data([position[0]], [position[1]])
        artists.belief_dot.set_data([istate[0]], [istate[1]])
        for circle, t in zip(artists.actual, drawn, strict=True):
            distance = float(np.linalg.norm(t - position))
            circle.set_visible(bool(np.isfinite(distance)))  # a position that lost precision
            if np.isfinite(distance):
                circle.set_radius(distance)
        radii = sensor.radii(received_intensity(towers, run.intensities[j], position))
        for i, circle in enumerate(artists.perceived):
            circle.set_visible(radii is not None)
            if radii is not None:
                circle.set_radius(float(radii[i]))
        if artists.belief:
            _move_belief(artists.belief, belief_of(run, j))
        at_catch = caught is not None and caught.stage == j + 1
        for artist in artists.caught:
            artist.set_visible(at_catch)
        state = "" if np.all(np.isfinite(istate)) else ": I-state empty"
        if at_catch:
            state += ", preimage outside the gate"
        artists.title.set_text(f"{name}: stage {j + 1} of {rows}{state}")

    return update


def frames(run: Run, *, max_frames: int = MAX_FRAMES) -> Iterator[np.ndarray]:
    """The animation's frames, ``(height, width, 3)`` uint8 RGB arrays, one per drawn stage.

    Built and drawn within :func:`illusion.viz.plots.plain_text` (no TeX), entered per frame so
    that nothing of it holds in the caller's code between frames.
    """
    with plain_text():
        fig, moving, update = _scene(run)
        canvas = FigureCanvasAgg(fig)
        for artist in moving:
            artist.set_animated(True)
        canvas.draw()  # the layout and the static background, once
        fig.set_layout_engine("none")
        background = canvas.copy_from_bbox(fig.bbox)
    for j in frame_rows(run.positions.shape[0], max_frames):
        with plain_text():
            update(int(j))
            canvas.restore_region(background)
            for artist in moving:
                fig.draw_artist(artist)
            image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
        yield image


def _atomic_path(path: Path, write: Callable[[str], None]) -> None:
    """``write(tmp)`` a temporary file beside ``path`` (same suffix), then rename it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        with naming(path):  # a full disk says which file (PIL's close names none)
            write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a figure is not
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_gif(images: list[np.ndarray], path: str, fps: int) -> None:
    from PIL import Image

    # One palette for every frame, from the first and the last (which hold every colour drawn):
    # quantizing each frame alone is slower and makes colours flicker.
    palette = Image.fromarray(np.vstack([images[0], images[-1]])).quantize(
        colors=128, method=Image.Quantize.MEDIANCUT
    )
    pictures = [
        Image.fromarray(a).quantize(palette=palette, dither=Image.Dither.NONE) for a in images
    ]
    durations = [round(1000 / fps)] * len(pictures)
    durations[-1] = max(durations[-1], round(1000 * HOLD_SECONDS))
    pictures[0].save(
        path, format="GIF", save_all=True, append_images=pictures[1:], duration=durations, loop=0
    )


def _write_mp4(images: list[np.ndarray], path: str, fps: int) -> None:
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RuntimeError("writing an MP4 needs ffmpeg on the PATH")
    height, width = images[0].shape[:2]
    hold = [images[-1]] * max(0, round(HOLD_SECONDS * fps) - 1)
    raw = b"".join(a.tobytes() for a in [*images, *hold])
    cmd = [
        ffmpeg,
        "-y",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{width}x{height}",
        "-r",
        str(fps),
        "-i",
        "-",
        "-an",
        "-c:v",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        "-f",
        "mp4",
        path,
    ]
    proc = subprocess.run(cmd, input=raw, capture_output=True, check=False)
    if proc.returncode != 0:
        message = proc.stderr.decode(errors="replace").strip().splitlines()
        raise RuntimeError(f"ffmpeg failed: {message[-1] if message else proc.returncode}")


def save_animation(
    run: Run, path: str | Path, *, max_frames: int = MAX_FRAMES, fps: int = FPS
) -> Path:
    """Write the animation of ``run`` to ``path``, a ``.gif`` or (with ffmpeg) an ``.mp4``.

    Raises
    ------
    RuntimeError
        An ``.mp4`` was asked for and ``ffmpeg`` is missing or failed.
    ValueError
        ``path`` ends neither in ``.gif`` nor in ``.mp4``.
    """
    path = Path(path)
    writers = {".gif": _write_gif, ".mp4": _write_mp4}
    writer = writers.get(path.suffix.lower())
    if writer is None:
        raise ValueError(f"an animation is a .gif or an .mp4, not {path.name!r}")
    if writer is _write_mp4 and shutil.which("ffmpeg") is None:
        raise RuntimeError("writing an MP4 needs ffmpeg on the PATH")
    images = list(frames(run, max_frames=max_frames))
    _atomic_path(path, lambda tmp: writer(images, tmp, fps))
    return path


def write_animations(
    run: Run, out: str | Path, stem: str = "trajectory", *, max_frames: int = MAX_FRAMES
) -> list[Path]:
    """``out/trajectory.gif``, and ``out/trajectory.mp4`` when ffmpeg is on the PATH.

    A failing ffmpeg is a warning, not an error: the GIF is the animation that is promised.
    """
    out = Path(out)
    images = list(frames(run, max_frames=max_frames))
    gif = out / f"{stem}.gif"
    _atomic_path(gif, lambda tmp: _write_gif(images, tmp, FPS))
    paths = [gif]
    if shutil.which("ffmpeg") is not None:
        mp4 = out / f"{stem}.mp4"
        try:
            _atomic_path(mp4, lambda tmp: _write_mp4(images, tmp, FPS))
            paths.append(mp4)
        except RuntimeError as exc:
            warnings.warn(f"no MP4 written: {exc}", RuntimeWarning, stacklevel=2)
    return paths
