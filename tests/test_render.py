"""Animations: a readable GIF and a well-formed SVG of the expected size."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image

from cramp.evaluation.rendering import Episode, canvas_size, render_gif, render_svg

SVG = "{http://www.w3.org/2000/svg}"


def _episode():
    grid = np.zeros((3, 5), dtype=bool)
    grid[1, 2] = True
    goals = np.array([[0, 4], [2, 0]])
    # Agent 0 walks right along row 0; agent 1 walks left along row 2: 4 steps.
    paths = np.array([[[0, c], [2, 4 - c]] for c in range(5)])
    return grid, goals, paths


def test_gif_has_one_frame_per_substep_and_the_canvas_size(tmp_path):
    grid, goals, paths = _episode()
    drawn, size = render_gif(tmp_path / "a.gif", grid, goals, [Episode(paths)], cell=10,
                             frames_per_step=2)
    assert size == canvas_size(3, 5, 1, 10, titled=False) == (50, 30)
    assert drawn == 4 * 2 + 1
    with Image.open(tmp_path / "a.gif") as image:
        assert image.size == (50, 30)
        assert image.n_frames == drawn
        image.seek(image.n_frames - 1)
        final = image.convert("RGB")
    # The obstacle cell is grey, an empty cell away from agents stays white.
    assert final.getpixel((25, 15)) == (128, 128, 128)
    assert final.getpixel((22, 2)) == (255, 255, 255)


def test_side_by_side_gif_and_svg(tmp_path):
    grid, goals, paths = _episode()
    other = np.concatenate([paths[:1], paths[:1], paths])  # two waits, then the same walk
    episodes = [Episode(paths, "lacam: 4 steps"), Episode(other, "greedy: 6 steps")]
    _, size = render_gif(tmp_path / "b.gif", grid, goals, episodes, cell=12)
    assert size == (2 * 5 * 12 + 12, 3 * 12 + 12)
    width, height = render_svg(tmp_path / "b.svg", grid, goals, episodes, cell=12, trail=2)
    assert (width, height) == size
    root = ET.parse(tmp_path / "b.svg").getroot()
    assert root.tag == f"{SVG}svg"
    assert (root.get("width"), root.get("height")) == (str(width), str(height))
    animations = root.findall(f".//{SVG}animateTransform")
    assert len(animations) == 2 * 2 * (2 + 1)  # panels x agents x (agent + trail copies)
    values = animations[0].get("values").split(";")
    assert len(values) == len(animations[0].get("keyTimes").split(";"))
    titles = [t.text for t in root.iter(f"{SVG}text") if t.text and ":" in t.text]
    assert titles == ["lacam: 4 steps", "greedy: 6 steps"]


@pytest.mark.slow  # a subprocess: interpreter, hydra and torch start-up
def test_render_entry_point_writes_both_files(tmp_path):
    out = tmp_path / "ep"
    done = subprocess.run(
        [sys.executable, "-m", "cramp.render", "planner=[lacam,greedy]", "cell=8",
         f"out={out}", "set=8_agents_20_size_0_density", "index=1"],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    with Image.open(f"{out}.gif") as image:
        assert image.size == canvas_size(20, 20, 2, 8, titled=True)
    assert ET.parse(f"{out}.svg").getroot().tag == f"{SVG}svg"
    bad = subprocess.run([sys.executable, "-m", "cramp.render", "colour=red"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown key 'colour'" in bad.stderr
