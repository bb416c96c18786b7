"""Animations of episodes in the style of the paper's Fig. 1: grey obstacles, numbered coloured
agents, dashed goal circles in the agent's colour, fading trails; one panel per planner, so two
planners can be compared side by side on the same instance.

Two outputs: an animated GIF drawn with Pillow (frames interpolated between steps) and an SVG
animated with SMIL (``animateTransform``), which browsers play without scripts. Both share the
layout of `canvas_size`: each panel is ``W*cell`` x ``H*cell`` pixels, panels are ``cell``
apart, and a title strip of ``cell`` pixels sits on top when any panel has a title.
"""

from __future__ import annotations

import colorsys
import os
from collections.abc import Sequence
from dataclasses import dataclass
from xml.sax.saxutils import escape

import numpy as np
from PIL import Image, ImageDraw, ImageFont

__all__ = ["Episode", "agent_colour", "canvas_size", "render_gif", "render_svg"]

OBSTACLE = (128, 128, 128)
FREE = (255, 255, 255)
GRID_LINE = (225, 225, 225)


@dataclass
class Episode:
    """One panel: positions ``int[T+1, A, 2]`` (row, col) and a title (planner, outcome)."""

    paths: np.ndarray
    title: str = ""


def agent_colour(index: int) -> tuple[int, int, int]:
    """A distinct, saturated colour per agent (golden-ratio steps around the hue circle)."""
    hue = (index * 0.618033988749895) % 1.0
    value = 0.85 if index % 2 == 0 else 0.65
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, value)
    return int(r * 255), int(g * 255), int(b * 255)


def canvas_size(height: int, width: int, panels: int, cell: int, titled: bool) -> tuple[int, int]:
    """``(pixel width, pixel height)`` of a drawing of ``panels`` H x W maps."""
    return panels * width * cell + (panels - 1) * cell, height * cell + (cell if titled else 0)


def _check(grid: np.ndarray, goals: np.ndarray, episodes: Sequence[Episode], cell: int) -> None:
    if not 1 <= len(episodes) <= 4:
        raise ValueError(f"render: give 1 to 4 episodes (panels), got {len(episodes)}")
    if isinstance(cell, bool) or int(cell) != cell or cell < 4:
        raise ValueError(f"render: cell must be an integer >= 4 pixels, got {cell!r}")
    for k, episode in enumerate(episodes):
        paths = np.asarray(episode.paths)
        if paths.ndim != 3 or paths.shape[1:] != (goals.shape[0], 2):
            raise ValueError(
                f"render: episode {k} paths must be [T+1, {goals.shape[0]}, 2], got {paths.shape}"
            )
        rows, cols = paths[..., 0], paths[..., 1]
        if rows.min() < 0 or cols.min() < 0 or rows.max() >= grid.shape[0] or (
            cols.max() >= grid.shape[1]
        ):
            raise ValueError(f"render: episode {k} leaves the {grid.shape[0]}x{grid.shape[1]} map")


def _padded(episodes: Sequence[Episode]) -> list[np.ndarray]:
    """Paths of equal length: a shorter episode holds its last positions."""
    length = max(np.asarray(e.paths).shape[0] for e in episodes)
    out = []
    for episode in episodes:
        paths = np.asarray(episode.paths, dtype=np.float64)
        if paths.shape[0] < length:
            paths = np.concatenate([paths, np.repeat(paths[-1:], length - paths.shape[0], 0)])
        out.append(paths)
    return out


def _trim_static_tail(all_paths: list[np.ndarray]) -> list[np.ndarray]:
    """Cut the steps after the last move in any panel (a stuck, failed episode would otherwise
    animate hundreds of identical steps); the final state is held instead."""
    last_move = 0
    for paths in all_paths:
        changed = np.flatnonzero(np.any(paths[1:] != paths[:-1], axis=(1, 2)))
        if changed.size:
            last_move = max(last_move, int(changed[-1]) + 1)
    return [paths[: last_move + 1] for paths in all_paths]


def _palette(first_frame: Image.Image, colours: list[tuple[int, int, int]]) -> Image.Image:
    """One 255-colour palette for every frame, from the first frame and a swatch of every
    agent colour at each trail shade: mapping frames onto it is ~50x cheaper than quantising
    each frame on its own."""
    shades = (0.0, 0.3, 0.5, 0.7, 0.95)
    swatch = Image.new("RGB", (len(shades) * 4, len(colours) * 4), FREE)
    draw = ImageDraw.Draw(swatch)
    for row, colour in enumerate(colours):
        for col, amount in enumerate(shades):
            draw.rectangle([col * 4, row * 4, col * 4 + 3, row * 4 + 3],
                           fill=_blend(colour, amount))
    source = Image.new("RGB", (first_frame.width + swatch.width,
                               max(first_frame.height, swatch.height)), FREE)
    source.paste(first_frame, (0, 0))
    source.paste(swatch, (first_frame.width, 0))
    return source.quantize(colors=255, method=Image.Quantize.MEDIANCUT)


def _blend(colour: tuple[int, int, int], amount: float) -> tuple[int, int, int]:
    """``colour`` faded toward white by ``amount`` in [0, 1]."""
    return tuple(int(c + (255 - c) * amount) for c in colour)  # type: ignore[return-value]


def _font(cell: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=max(6, int(cell * 0.5)))
    except TypeError:  # Pillow < 10.1 has one fixed-size bitmap font
        return ImageFont.load_default()


def _background(grid: np.ndarray, goals: np.ndarray, cell: int) -> Image.Image:
    height, width = grid.shape
    image = Image.new("RGB", (width * cell, height * cell), FREE)
    draw = ImageDraw.Draw(image)
    for r, c in zip(*np.nonzero(grid), strict=True):
        draw.rectangle([c * cell, r * cell, (c + 1) * cell - 1, (r + 1) * cell - 1], fill=OBSTACLE)
    for k in range(1, width):
        draw.line([(k * cell, 0), (k * cell, height * cell)], fill=GRID_LINE)
    for k in range(1, height):
        draw.line([(0, k * cell), (width * cell, k * cell)], fill=GRID_LINE)
    radius = cell * 0.42
    for agent, (r, c) in enumerate(np.asarray(goals)):
        cx, cy = (c + 0.5) * cell, (r + 0.5) * cell
        box = [cx - radius, cy - radius, cx + radius, cy + radius]
        # A dashed circle: 12 arcs of 15 degrees, 15 degrees apart.
        for start in range(0, 360, 30):
            draw.arc(box, start, start + 15, fill=agent_colour(agent), width=max(1, cell // 12))
    return image


def render_gif(
    path: str | os.PathLike[str],
    grid: np.ndarray,
    goals: np.ndarray,
    episodes: Sequence[Episode],
    *,
    cell: int = 24,
    frames_per_step: int = 2,
    frame_ms: int = 80,
    trail: int = 6,
) -> tuple[int, tuple[int, int]]:
    """Write an animated GIF of ``episodes`` (panels side by side on the same map and goals).

    Returns ``(frames drawn, (width, height))``: ``T * frames_per_step + 1`` frames, where ``T``
    is the last step on which any agent moves (the final frame is held for a second). Pillow
    merges identical consecutive frames when saving, so the file can hold fewer.
    """
    grid = np.asarray(grid, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64)
    _check(grid, goals, episodes, cell)
    if frames_per_step < 1:
        raise ValueError(f"frames_per_step must be >= 1, got {frames_per_step}")
    titled = any(e.title for e in episodes)
    size = canvas_size(grid.shape[0], grid.shape[1], len(episodes), cell, titled)
    top = cell if titled else 0
    panel_w = grid.shape[1] * cell
    background = Image.new("RGB", size, FREE)
    board = _background(grid, goals, cell)
    header = ImageDraw.Draw(background)
    font = _font(cell)
    for k, episode in enumerate(episodes):
        x0 = k * (panel_w + cell)
        background.paste(board, (x0, top))
        if episode.title:
            header.text((x0 + 2, top / 2), episode.title, fill=(0, 0, 0), font=font, anchor="lm")
    all_paths = _trim_static_tail(_padded(episodes))
    steps = all_paths[0].shape[0] - 1
    num_agents = goals.shape[0]
    colours = [agent_colour(a) for a in range(num_agents)]
    radius = cell * 0.36
    frames: list[Image.Image] = []
    palette = None
    for f in range(steps * frames_per_step + 1):
        t = f / frames_per_step
        base, frac = int(np.floor(t)), t - np.floor(t)
        image = background.copy()
        draw = ImageDraw.Draw(image)
        for k, paths in enumerate(all_paths):
            x0 = k * (panel_w + cell)
            nxt = min(base + 1, steps)
            now = paths[base] * (1 - frac) + paths[nxt] * frac
            for agent in range(num_agents):
                # Trail: the last `trail` step positions, older segments paler.
                points = [paths[s, agent] for s in range(max(0, base - trail), base + 1)]
                points.append(now[agent])
                for j in range(len(points) - 1):
                    fade = 1.0 - (j + 1) / len(points)
                    (r0, c0), (r1, c1) = points[j], points[j + 1]
                    draw.line(
                        [(x0 + (c0 + 0.5) * cell, top + (r0 + 0.5) * cell),
                         (x0 + (c1 + 0.5) * cell, top + (r1 + 0.5) * cell)],
                        fill=_blend(colours[agent], 0.3 + 0.65 * fade),
                        width=max(1, cell // 6),
                    )
            for agent in range(num_agents):
                r, c = now[agent]
                cx, cy = x0 + (c + 0.5) * cell, top + (r + 0.5) * cell
                draw.ellipse([cx - radius, cy - radius, cx + radius, cy + radius],
                             fill=colours[agent])
                draw.text((cx, cy), str(agent), fill=(255, 255, 255), font=font, anchor="mm")
        if palette is None:
            palette = _palette(image, colours)
        frames.append(image.quantize(palette=palette, dither=Image.Dither.NONE))
    durations = [frame_ms] * len(frames)
    durations[-1] = max(frame_ms, 1000)
    frames[0].save(
        os.fspath(path), save_all=True, append_images=frames[1:], duration=durations, loop=0,
        optimize=False, disposal=1,
    )
    return len(frames), size


def _hex(colour: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*colour)


def render_svg(
    path: str | os.PathLike[str],
    grid: np.ndarray,
    goals: np.ndarray,
    episodes: Sequence[Episode],
    *,
    cell: int = 24,
    step_s: float = 0.25,
    trail: int = 4,
) -> tuple[int, int]:
    """Write an SVG animated with SMIL (loops forever); returns ``(width, height)`` in px.

    Each agent is a numbered disc moved by one ``animateTransform`` through its positions (one
    key time per step). The trail is ``trail`` paler copies of the disc replaying the same path
    one, two, ... steps late.
    """
    grid = np.asarray(grid, dtype=bool)
    goals = np.asarray(goals, dtype=np.int64)
    _check(grid, goals, episodes, cell)
    if not step_s > 0:
        raise ValueError(f"step_s must be > 0 seconds, got {step_s!r}")
    titled = any(e.title for e in episodes)
    width, height = canvas_size(grid.shape[0], grid.shape[1], len(episodes), cell, titled)
    top = cell if titled else 0
    panel_w = grid.shape[1] * cell
    all_paths = _trim_static_tail(_padded(episodes))
    steps = all_paths[0].shape[0] - 1
    duration = max(steps, 1) * step_s + 1.0  # hold the final state for a second
    key_times = ";".join(f"{min(1.0, s * step_s / duration):.5f}" for s in range(steps + 1))
    key_times += ";1"
    radius = cell * 0.36
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}">',
        f'<rect x="0" y="0" width="{width}" height="{height}" fill="white"/>',
    ]
    for k, (episode, paths) in enumerate(zip(episodes, all_paths, strict=True)):
        x0 = k * (panel_w + cell)
        out.append(f'<g transform="translate({x0},{top})">')
        if episode.title:
            out.append(f'<text x="2" y="{-cell * 0.3:.1f}" font-family="sans-serif" '
                       f'font-size="{cell * 0.55:.1f}">{escape(episode.title)}</text>')
        out.append(f'<rect width="{panel_w}" height="{grid.shape[0] * cell}" fill="white" '
                   'stroke="#e1e1e1"/>')
        for r, c in zip(*np.nonzero(grid), strict=True):
            out.append(f'<rect x="{c * cell}" y="{r * cell}" width="{cell}" height="{cell}" '
                       f'fill="{_hex(OBSTACLE)}"/>')
        for agent, (r, c) in enumerate(goals):
            out.append(
                f'<circle cx="{(c + 0.5) * cell:.1f}" cy="{(r + 0.5) * cell:.1f}" '
                f'r="{cell * 0.42:.1f}" fill="none" stroke="{_hex(agent_colour(agent))}" '
                f'stroke-width="{max(1.0, cell / 12):.1f}" stroke-dasharray="{cell * 0.18:.1f}"/>'
            )
        for agent in range(goals.shape[0]):
            colour = agent_colour(agent)
            centres = [((c + 0.5) * cell, (r + 0.5) * cell) for r, c in paths[:, agent]]
            for lag in range(trail, -1, -1):
                # lag 0 is the agent; lag j replays the path j steps late, paler and smaller.
                delayed = [centres[0]] * lag + centres[: len(centres) - lag]
                values = ";".join(f"{x:.1f} {y:.1f}" for x, y in delayed)
                values += f";{delayed[-1][0]:.1f} {delayed[-1][1]:.1f}"
                fill = _hex(colour if lag == 0 else _blend(colour, 0.35 + 0.5 * lag / (trail + 1)))
                size = radius if lag == 0 else radius * (0.7 - 0.3 * lag / (trail + 1))
                out.append(f'<g transform="translate({delayed[0][0]:.1f} {delayed[0][1]:.1f})">')
                out.append(
                    f'<animateTransform attributeName="transform" type="translate" '
                    f'values="{values}" keyTimes="{key_times}" dur="{duration:.2f}s" '
                    'repeatCount="indefinite" calcMode="linear"/>'
                )
                out.append(f'<circle r="{size:.1f}" fill="{fill}"/>')
                if lag == 0:
                    out.append(
                        f'<text text-anchor="middle" dominant-baseline="central" '
                        f'font-family="sans-serif" font-size="{cell * 0.45:.1f}" '
                        f'fill="white">{agent}</text>'
                    )
                out.append("</g>")
        out.append("</g>")
    out.append("</svg>")
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("\n".join(out) + "\n")
    return width, height
