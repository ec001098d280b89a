"""What makes layers hard to count in the simulated webcam's picture, cloth by cloth.

Each test names one property of a real picture that the image classifiers' failures on the
unseen cloths come from (docs/simulator.md, "The camera's view"): how far a cloth flattens
between the pads, creases that a white towel fills with its own light, a print whose lines
look like creases, a terry towel's ragged pile, the webcam's highlight roll-off.
"""

import numpy as np
import pytest

from hw_daemons.camera import render
from hw_daemons.camera.render import APPEARANCES, PX_PER_MM, CameraState, Renderer, cloth_texture
from hw_daemons.world import ManualClock, World
from hw_daemons.world.cloth import get_cloth
from tests.test_camera import closed_on, held


def state_of(cloth: str, k: int) -> CameraState:
    return held(closed_on(World(seed=3, cloth=cloth, clock=ManualClock()), 0.2346), k)


def wad_per_layer_px(cloth: str) -> float:
    """Mean thickness (px) of one held layer between the pads, over grasps."""
    gaps = [Renderer(160, 120, seed=s).layout(state_of(cloth, 2))["gap"] / 2 for s in range(12)]
    return float(np.mean(gaps))


def test_a_stiff_cloth_flattens_less_between_the_pads_than_a_soft_towel():
    kept = {c: wad_per_layer_px(c) / (get_cloth(c).thickness_mm * PX_PER_MM) for c in APPEARANCES}
    # the world's compliance: gray 0.8, white 0.62, patterned 0.3
    assert kept["patterned_cloth"] > kept["white_towel"] + 0.05 > kept["gray_towel"] + 0.1


def crease_contrast(cloth: str) -> float:
    """How much darker the creases between the flat stack's layers are than the layers (fraction)."""
    state = state_of(cloth, 0)
    r = Renderer(seed=0)
    frame = r.render(state, np.random.default_rng(0)).astype(float)
    lay = r.layout(state)
    u = lay["tip"][0] + 60                         # right of the fingers, over the flat stack
    stack_px = int(sum(state.layer_thickness) * 1000 * PX_PER_MM)
    column = frame[lay["table"] - stack_px + 2:lay["table"], u - 20:u + 20].mean(axis=(1, 2))
    body = np.median(column)
    return (body - column.min()) / body


def test_a_white_towel_fills_its_creases_with_its_own_light():
    gray, white = crease_contrast("gray_towel"), crease_contrast("white_towel")
    assert gray > 0.3
    assert white < gray / 3


def test_the_print_draws_lines_along_the_cloth_as_close_as_the_layers():
    # rows of the texture with a printed line (darker than the cloth between the lines)
    tex = cloth_texture("patterned_cloth").mean(axis=(1, 2))
    lines = np.flatnonzero(tex < np.median(tex) - 15)
    starts = lines[np.diff(np.concatenate([[-10], lines])) > 1]
    spacing = np.median(np.diff(starts))
    one_layer = wad_per_layer_px("patterned_cloth")
    assert spacing <= one_layer


def outline_rows(cloth: str) -> np.ndarray:
    """Per column of the held layers' strip, how many rows the cloth covers."""
    r = Renderer(seed=0)
    r.render(state_of(cloth, 2), np.random.default_rng(0))
    cover = r._look.lifted[..., 3] > 0
    return cover.sum(axis=0)


def test_a_terry_towels_pile_makes_the_wad_ragged_and_a_weave_keeps_it_straight():
    assert np.std(outline_rows("gray_towel")) > 1.0
    assert np.std(outline_rows("white_towel")) > 1.0
    assert np.std(outline_rows("patterned_cloth")) < 0.5


def test_the_webcam_rolls_off_its_highlights():
    expose, KNEE = render.expose, render.KNEE
    dark = expose(np.array([100.0, 110.0]))
    bright = expose(np.array([240.0, 250.0]))
    assert np.diff(dark.astype(int))[0] == 10            # linear below the knee
    assert np.diff(bright.astype(int))[0] <= 4            # a white towel's loops keep little contrast
    assert expose(np.array([1e4]))[0] < 255 and expose(np.array([KNEE - 1]))[0] == KNEE - 1
    ramp = expose(np.linspace(0, 400, 200))
    assert np.all(np.diff(ramp.astype(int)) >= 0)


@pytest.mark.parametrize("cloth", sorted(APPEARANCES))
def test_every_cloth_is_brighter_than_the_lab_backdrop_behind_it(cloth):
    # the dark backdrop of the robot cell: every cloth stands out from it the same way round
    state = state_of(cloth, 0)
    r = Renderer(seed=0)
    frame = r.render(state, np.random.default_rng(0)).astype(float)
    lay = r.layout(state)
    u = lay["tip"][0] + 60
    wall = frame[20:60, u - 20:u + 20].mean()
    stack = frame[lay["table"] - 6:lay["table"] - 2, u - 20:u + 20].mean()
    assert stack > wall + 20
