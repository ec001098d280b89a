"""What a webcam ~30 cm from the fingertip sees of the simulated world.

A side view (x, into the stack, to the right; z up) at ``PX_PER_MM`` pixels
per millimetre, aimed at where the fingers close in the protocol
(``AIM_OFFSET_M`` from the arm's start pose). It shows:

- the robot cell's dark backdrop and the table's front edge;
- the folded stack on the table: one band per layer, each in its cloth's
  colour and texture, a crease under each layer, a rounded fold at the
  stack's edge;
- the two fingers coming in at the 30-degree tilt (the lower one carries
  the ReSkin pad), open or closed;
- when the fingers hold layers: the top ``holding`` layers of the stack,
  lifted to the fingers, squeezed between the pads and draped back down to
  the stack. How many bands there are, and how thick the wad is, is what
  an image classifier can learn -- for the cloth it was trained on.

What makes the layers hard to count comes from each cloth's own properties
(the world's cloth table and ``APPEARANCES``), not from a rate: a layer
flattens between the pads by its compliance; the fingertips' lips hide the
wad's rims; a light cloth fills its creases with its own light; a print's
lines along the cloth look like creases; a terry towel's pile makes every
edge ragged; the webcam rolls off its highlights (``expose``).

Per session (the renderer's seed) the webcam is aimed a little elsewhere and
the room's light differs; per grasp (drawn from the renderer's seed, the
grasp's number and the stack) the light changes (gain, tint) and the camera
sits a few pixels elsewhere; per frame (drawn from the caller's generator)
the sensor adds noise and the picture shakes by a pixel now and then.

Cheap by construction: cloth textures are rendered once per cloth; the
background, the flat stack and the light are composed once per grasp; a
frame is then a copy of that picture with the lifted layers and the fingers
pasted where the arm is, a slice (the shake) and one uint8 add (the noise).
``bench/bench_camera.py`` measures it.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraState", "Renderer", "APPEARANCES", "Appearance", "PX_PER_MM", "AIM_OFFSET_M"]

#: Image scale at the fingertip: a 640-pixel-wide webcam image spans 256 mm.
PX_PER_MM = 2.5
#: Where the camera is aimed, from the arm's start pose (m, x and z): the
#: fingertip after the protocol's 4 cm slide and 2 cm lift at a typical height.
AIM_OFFSET_M = (0.04, -0.005)
#: Extra border rendered around the frame, so the per-grasp camera offset is a slice.
PAD_PX = 12
#: Per-grasp camera offset (px, std) and light (gain range, tint std per channel).
OFFSET_STD_PX = 3.0
GAIN_RANGE = (0.8, 1.2)
TINT_STD = 0.025
#: Per session (per renderer seed): the webcam's stand is never put back exactly where it
#: was, and the room's light is another day's: where it is aimed (px, std) and the light
#: (gain range, tint std). A classifier trained in one session is tested in another.
SESSION_OFFSET_STD_PX = 3.0
SESSION_GAIN_RANGE = (0.93, 1.07)
SESSION_TINT_STD = 0.02
#: The webcam's response: linear up to ``KNEE`` grey levels, then compressed towards
#: white (a cheap sensor's highlight roll-off): a white towel's loops and creases, lit
#: near the top of the range, keep little of their contrast.
KNEE = 190.0
#: Per-frame sensor noise (std of the grey levels; values are clipped so the add never wraps).
NOISE_STD = 2.5
NOISE_MAX = 8
#: Chance per frame that the picture is shaken by one pixel.
SHAKE_P = 0.2
#: A held layer squeezed between the pads keeps ``1 - SQUEEZE_PRESS * compliance`` of its
#: thickness (the world's cloth: a soft towel flattens more than a stiff print), jittered
#: per layer and grasp by ``SQUEEZE_JITTER``.
SQUEEZE_PRESS, SQUEEZE_JITTER = 0.5, 0.25
#: How dark the crease between two held layers would be on a black cloth; a lighter cloth
#: fills its own creases with the light it scatters (shadow kept = 1 - depth * (1 - albedo)).
CREASE_DEPTH = 0.95
#: The fingertips' rubber lips hang over the pinch from the camera's side: they hide this
#: much (mm) of the wad along each pad, so only its middle shows between the fingers.
LIP_MM = 0.8
#: Finger geometry (mm): body length and width, pad length, gap when open, tilt.
FINGER_LEN_MM, FINGER_W_MM, PAD_LEN_MM, OPEN_GAP_MM, TILT_DEG = 60.0, 10.0, 14.0, 22.0, 30.0
#: The lifted layers drape back to the stack over this length (mm) right of the tip.
DRAPE_MM = 36.0
#: The wall above the table, the table's front below it (RGB, before the light).
WALL_RGB, WALL_GRADIENT = (74, 76, 82), 14.0
TABLE_RGB, TABLE_EDGE_RGB = (112, 84, 58), (150, 120, 90)
FINGER_RGB, FINGER_EDGE_RGB = (58, 60, 66), (96, 98, 106)
PAD_RGB, PCB_RGB = (28, 28, 34), (196, 120, 44)
#: Size (px) of the pre-rendered texture of each cloth.
TEXTURE_SHAPE = (256, 1024)


@dataclass(frozen=True)
class Appearance:
    """How a cloth looks: base colour, surface texture and its layer shadows.

    Parameters
    ----------
    rgb : (r, g, b)
        Base colour under the lab's light.
    texture : {"terry", "weave"}
        Terry towel (loops: speckle) or a woven cloth (fine regular grain).
    grain : float
        Amplitude of the texture (grey levels).
    stripes : tuple of ((r, g, b), period_px, width_px), optional
        A printed pattern: coloured stripes across the cloth (vertical in
        the picture), each with its period.
    bars : tuple of ((r, g, b), period_px, width_px), optional
        Printed lines along the cloth (horizontal in the picture): on a
        layer's edge they look like the crease between two layers.
    pile_mm : float
        How far loose fibres (a terry towel's loops) stick out of a layer's
        edge: the edges between held layers and the wad's outline are ragged
        by this much, column by column.
    """

    rgb: tuple[int, int, int]
    texture: str
    grain: float
    stripes: tuple = ()
    bars: tuple = ()
    pile_mm: float = 0.0

    @property
    def albedo(self) -> float:
        """The cloth's brightness (0-1, the lab light's luminance weights)."""
        r, g, b = self.rgb
        return (0.299 * r + 0.587 * g + 0.114 * b) / 255.0

    @property
    def shadow(self) -> float:
        """Brightness kept in the crease under a layer: a white towel's creases are filled by
        the light its own loops scatter into them, a grey one's stay dark."""
        return 1.0 - CREASE_DEPTH * (1.0 - self.albedo)


#: The paper's cloths as the webcam sees them: a mid-grey terry towel (the
#: training cloth), a white terry towel, a cream cloth printed with blue and red stripes.
APPEARANCES: dict[str, Appearance] = {
    "gray_towel": Appearance((118, 118, 124), "terry", 16.0, pile_mm=0.8),
    "white_towel": Appearance((232, 230, 222), "terry", 12.0, pile_mm=1.0),
    "patterned_cloth": Appearance((214, 200, 168), "weave", 6.0,
                                  stripes=(((40, 70, 150), 14, 5), ((170, 40, 44), 38, 3)),
                                  bars=(((40, 70, 150), 7, 2), ((170, 40, 44), 19, 1)), pile_mm=0.1),
}


def expose(lit: np.ndarray) -> np.ndarray:
    """Grey levels the webcam records for ``lit`` (scene brightness x light, any float array):
    the response's highlight roll-off above ``KNEE``, clipped so the per-frame noise never wraps."""
    top = 255.0 - NOISE_MAX
    room = top - KNEE
    out = np.where(lit > KNEE, KNEE + room * (1.0 - np.exp(-(lit - KNEE) / room)), lit)
    return np.clip(out, NOISE_MAX, top).astype(np.uint8)


def appearance(cloth: str) -> Appearance:
    try:
        return APPEARANCES[cloth]
    except KeyError:
        raise ValueError(f"the camera does not know how cloth {cloth!r} looks; "
                         f"known: {', '.join(APPEARANCES)}") from None


@functools.lru_cache(maxsize=8)
def cloth_texture(cloth: str) -> np.ndarray:
    """The cloth's surface, ``TEXTURE_SHAPE`` float32 RGB (0-255), rendered once per cloth."""
    a = appearance(cloth)
    h, w = TEXTURE_SHAPE
    rng = np.random.default_rng(zlib.crc32(cloth.encode()))
    img = np.empty((h, w, 3), np.float32)
    img[:] = a.rgb
    if a.texture == "terry":
        # loops: speckle blurred over ~2 px, plus a coarser mottling
        speck = _blur(rng.normal(0, 1, (h, w)), 2)
        mottle = _blur(rng.normal(0, 1, (h, w)), 9)
        lum = a.grain * (speck / speck.std() + 0.5 * mottle / mottle.std())
    else:
        # weave: a regular grain along both threads
        yy, xx = np.mgrid[0:h, 0:w]
        lum = a.grain * (np.sin(xx * 2.1) * np.sin(yy * 2.1) + 0.5 * rng.normal(0, 1, (h, w)))
    img += lum[..., None]
    for rgb, period, width in a.stripes:
        cols = (np.arange(w) % period) < width
        img[:, cols] = 0.35 * img[:, cols] + 0.65 * np.asarray(rgb, np.float32)
    for rgb, period, width in a.bars:
        rows = (np.arange(h) % period) < width
        img[rows, :] = 0.35 * img[rows, :] + 0.65 * np.asarray(rgb, np.float32)
    return np.clip(img, 0, 255)


def _blur(a: np.ndarray, r: int, axes=(0, 1)) -> np.ndarray:
    """Box blur of radius ``r`` along ``axes`` (cumulative sums; wraps at the edges)."""
    for axis in axes:
        c = np.cumsum(np.concatenate([np.take(a, range(-r - 1, 0), axis), a,
                                      np.take(a, range(0, r), axis)], axis), axis=axis)
        n = a.shape[axis]
        a = (np.take(c, range(2 * r + 1, 2 * r + 1 + n), axis)
             - np.take(c, range(0, n), axis)) / (2 * r + 1)
    return a


@dataclass(frozen=True)
class CameraState:
    """The part of the world the camera sees (all m, absolute, like the world's).

    Build it with :meth:`from_world`; a renderer needs nothing else.
    """

    cloth: str
    ee: tuple[float, float]             # fingertip (x, z)
    closed: bool
    holding: int                        # layers between the fingers (0 when open)
    layer_thickness: tuple[float, ...]  # the stack's layers, top first
    table_z: float
    edge_x: float                       # where the stack's folded edge is
    start: tuple[float, float]          # the arm's start pose (x, z): where the camera is aimed from
    grasp: int                          # closes so far: the light and the camera change per grasp

    @classmethod
    def from_world(cls, world) -> "CameraState":
        """The state of a :class:`hw_daemons.world.World` now."""
        truth = world.ground_truth()
        stack = truth["stack"]
        x, _, z = truth["ee_position"]
        return cls(cloth=truth["cloth"], ee=(float(x), float(z)), closed=bool(truth["gripper_closed"]),
                   holding=int(truth["holding"]),
                   layer_thickness=tuple(float(t) for t in stack["layer_thickness_m"]),
                   table_z=float(stack["table_z"]), edge_x=float(world.edge_x),
                   start=(float(world.start[0]), float(world.start[2])), grasp=int(truth["grasps"]))


@dataclass
class _GraspLook:
    """What one grasp's picture is built from (see ``Renderer._look``)."""

    key: tuple
    base: np.ndarray          # lit, clipped background + flat stack, padded canvas, uint8
    lifted: np.ndarray | None  # the lifted layers as a strip (rows, cols, 4) uint8 (RGB + cover), or None
    lifted_rows: int
    finger: np.ndarray        # lit finger sprite (h, w, 3) uint8
    finger_mask: np.ndarray   # (h, w) bool
    pad_rows: int             # the wad's thickness in px (0 when nothing is held)
    offset: tuple[int, int]   # camera offset this grasp (du, dv)
    margin: int = 0           # rows of loose fibres above and below the wad in ``lifted``


class Renderer:
    """Renders camera frames from :class:`CameraState`.

    Parameters
    ----------
    width, height : int
        Frame size (px).
    seed : int
        Seeds what changes per grasp (light, camera offset, texture
        placement, how the held layers squeeze): the same seed and the same
        states give the same pictures, whatever the per-frame generator does.

    ``render(state, rng)`` returns one (height, width, 3) uint8 RGB frame;
    ``rng`` (a ``numpy.random.Generator``) draws the per-frame noise and shake.
    Not thread-safe: one renderer per camera.
    """

    def __init__(self, width: int = 640, height: int = 480, seed: int = 0):
        if not (16 <= width <= 4096 and 16 <= height <= 4096):
            raise ValueError(f"camera frame size {width}x{height} is outside 16..4096 px")
        self.width, self.height, self.seed = int(width), int(height), int(seed)
        self._ch, self._cw = self.height + 2 * PAD_PX, self.width + 2 * PAD_PX
        self._look: _GraspLook | None = None
        self._noise = self._noise_bank()
        self._canvas = np.empty((self._ch, self._cw, 3), np.uint8)
        self._canvas_key: tuple | None = None
        self._finger_shape = _finger_mask()
        session = np.random.default_rng([self.seed, 0x5E55])
        self._aim = tuple(float(v) for v in np.round(session.normal(0, SESSION_OFFSET_STD_PX, 2)))
        self._light = session.uniform(*SESSION_GAIN_RANGE) * session.normal(1.0, SESSION_TINT_STD, 3)

    # ---------------------------------------------------------------- geometry
    def _uv(self, state: CameraState, x: float, z: float) -> tuple[float, float]:
        """Canvas pixel (u right, v down) of the world point (x, z)."""
        ax, az = state.start[0] + AIM_OFFSET_M[0], state.start[1] + AIM_OFFSET_M[1]
        return (self._cw / 2 + self._aim[0] + (x - ax) * 1000 * PX_PER_MM,
                self._ch / 2 + self._aim[1] - (z - az) * 1000 * PX_PER_MM)

    # ---------------------------------------------------------------- per grasp
    def _grasp_look(self, state: CameraState) -> _GraspLook:
        key = (state.cloth, state.layer_thickness, state.table_z, state.edge_x, state.start,
               state.grasp, state.holding if state.closed else 0)
        if self._look is not None and self._look.key == key:
            return self._look
        tex = cloth_texture(state.cloth)
        look = appearance(state.cloth)
        stack_key = zlib.crc32(np.asarray(state.layer_thickness, np.float64).tobytes())
        rng = np.random.default_rng([self.seed, state.grasp, stack_key])
        gain = self._light * rng.uniform(*GAIN_RANGE) * rng.normal(1.0, TINT_STD, 3)
        offset = tuple(int(v) for v in np.clip(np.round(rng.normal(0, OFFSET_STD_PX, 2)), -PAD_PX + 1, PAD_PX - 1))
        tex_at = rng.integers(0, TEXTURE_SHAPE, size=(len(state.layer_thickness), 2))
        held = state.holding if state.closed else 0

        canvas = np.empty((self._ch, self._cw, 3), np.float32)
        _, v_table = self._uv(state, state.edge_x, state.table_z)
        v_table = int(round(v_table))
        rows = np.arange(self._ch, dtype=np.float32)[:, None, None]
        canvas[:] = np.asarray(WALL_RGB, np.float32) + WALL_GRADIENT * (rows / self._ch - 0.5)
        canvas[max(v_table, 0):] = TABLE_RGB
        canvas[max(v_table, 0):max(v_table + 2, 0)] = TABLE_EDGE_RGB
        u_edge, _ = self._uv(state, state.edge_x, state.table_z)
        # the flat stack: the layers not held, bottom first, then (drawn by the
        # dynamic part) the held ones lifted to the fingers
        thick_px = [t * 1000 * PX_PER_MM for t in state.layer_thickness]
        v_bottom = float(v_table)
        flat = list(range(len(thick_px) - 1, held - 1, -1))      # indices, bottom layer first
        for i in flat:
            top = v_bottom - thick_px[i]
            self._paint_layer(canvas, tex, look, top, v_bottom, u_edge, tex_at[i])
            v_bottom = top
        lifted, lifted_rows, margin = None, 0, 0
        if held:
            lifted, lifted_rows, margin = self._wad(state.cloth, tex, look, held, tex_at, rng, gain)
        base = expose(canvas * gain)
        mask = self._finger_shape
        finger = np.empty(mask.shape + (3,), np.float32)
        finger[:] = FINGER_RGB
        edge = mask & ~np.roll(mask, 2, axis=0)
        finger[edge] = FINGER_EDGE_RGB
        finger = expose(finger * gain)
        self._look = _GraspLook(key, base, lifted, lifted_rows, finger, mask,
                                lifted_rows if held else 0, offset, margin)
        self._canvas_key = None
        return self._look

    def _wad(self, cloth: str, tex, look: Appearance, held: int, tex_at, rng, gain):
        """The held layers as one strip, top layer on top: ``(strip, rows, margin)``.

        Each layer squeezed to its cloth's share (``SQUEEZE_PRESS``, the world's compliance),
        the crease under it as dark as the cloth lets it be (``Appearance.shadow``), the
        edges between layers and the wad's outline ragged by the cloth's pile, column by
        column. ``strip[..., 3]`` is 255 where cloth covers the pixel; the strip has
        ``margin`` rows of loose fibres above and below its ``rows``.
        """
        thickness_mm, compliance = _cloth_mm(cloth)
        squeeze = (1 - SQUEEZE_PRESS * compliance) * rng.uniform(1 - SQUEEZE_JITTER, 1 + SQUEEZE_JITTER, held)
        bands = [max(2, int(round(thickness_mm * squeeze[j] * PX_PER_MM))) for j in range(held)]
        rows = int(sum(bands))
        pile = look.pile_mm * PX_PER_MM
        margin = int(np.ceil(1.5 * pile))
        w = self._cw
        # where each edge lies per column (0 = the wad's top, rows = its bottom), ragged by the pile
        nominal = np.concatenate([[0.0], np.cumsum(bands)]).astype(np.float32)
        wiggle = _blur(rng.normal(0.0, 1.0, (held + 1, w)), 2, axes=(1,))
        wiggle = np.clip(wiggle / max(float(wiggle.std()), 1e-6), -1.5, 1.5)
        edges = nominal[:, None] + pile * wiggle                        # (held + 1, w)
        y = (np.arange(rows + 2 * margin, dtype=np.float32) - margin + 0.5)[:, None]
        layer = np.zeros((len(y), w), np.int64)
        for j in range(1, held):
            layer += y >= edges[j][None, :]
        th, tw = tex.shape[:2]
        ty, tx = tex_at[:held, 0][layer], tex_at[:held, 1][layer]
        rr = (ty + np.arange(len(y))[:, None]) % th
        cc = (tx + np.arange(w)[None, :]) % tw
        strip = tex[rr, cc].copy()
        crease = np.zeros(strip.shape[:2], bool)
        for j in range(1, held + 1):
            crease |= np.abs(y - edges[j][None, :]) < 1.0
        strip[crease] *= look.shadow
        cover = (y >= edges[0][None, :]) & (y < edges[held][None, :])
        out = np.empty(strip.shape[:2] + (4,), np.uint8)
        out[..., :3] = expose(strip * gain)
        out[..., 3] = np.where(cover, 255, 0)
        return out, rows, margin

    def _paint_layer(self, canvas, tex, look: Appearance, top: float, bottom: float, u_edge: float,
                     at) -> None:
        """One flat layer from its folded edge at ``u_edge`` to the right of the canvas."""
        v0, v1 = int(round(top)), int(round(bottom))
        if v1 <= v0:
            v1 = v0 + 1
        v0c, v1c = max(v0, 0), min(v1, self._ch)
        u0 = int(round(u_edge))
        if v1c <= v0c or u0 >= self._cw:
            return
        h, w = v1c - v0c, self._cw - max(u0, 0)
        ty, tx = int(at[0]), int(at[1])
        band = _tile(tex, ty, tx, h, w).copy()
        band[-1] *= look.shadow                     # the shadow under the layer
        # the rounded fold: the first columns are cut to a half circle and darker
        r = (v1 - v0) / 2
        if r >= 1:
            cols = np.arange(min(int(np.ceil(r)), w))
            ys = np.arange(v0c, v1c)[:, None] - (v0 + r - 0.5)
            inside = (cols[None, :] - r) ** 2 + ys ** 2 <= r * r
            keep = inside | (cols[None, :] >= r)
            band[:, :len(cols)] *= np.where(keep, 0.85, 1.0)[..., None]
            region = canvas[v0c:v1c, max(u0, 0):max(u0, 0) + len(cols)]
            region[keep[:, :region.shape[1]]] = band[:, :len(cols)][keep[:, :region.shape[1]]]
            canvas[v0c:v1c, max(u0, 0) + len(cols):] = band[:, len(cols):]
        else:
            canvas[v0c:v1c, max(u0, 0):] = band

    # ---------------------------------------------------------------- per frame
    def _compose(self, state: CameraState, look: _GraspLook) -> np.ndarray:
        """The padded canvas for this arm position (cached while nothing moves)."""
        u_tip, v_tip = self._uv(state, *state.ee)
        key = (look.key, round(u_tip, 1), round(v_tip, 1), state.closed)
        if self._canvas_key == key:
            return self._canvas
        c = self._canvas
        np.copyto(c, look.base)
        gap = look.pad_rows if state.closed else int(round(OPEN_GAP_MM * PX_PER_MM))
        ut, vt = int(round(u_tip)), int(round(v_tip))
        w_px = int(round(FINGER_W_MM * PX_PER_MM))
        # lower finger: its pad (the ReSkin) on top, at the fingertip's z; the
        # upper finger lies parallel above it, the wad (or the open gap) between
        self._paste_finger(c, look, ut, vt)
        self._pad(c, ut, vt, vt + 3, PAD_RGB)
        self._pad(c, ut, vt + 3, vt + 4, PCB_RGB)
        if look.lifted is not None and state.closed:
            self._paint_lifted(c, state, look, ut, vt)
            # the rubber lips of both fingertips, on the camera's side, hide the wad's rims
            lip = int(round(LIP_MM * PX_PER_MM))
            self._pad(c, ut, vt - lip, vt, PAD_RGB)
            self._pad(c, ut, vt - gap, vt - gap + lip, PAD_RGB)
        self._paste_finger(c, look, ut, vt - gap - w_px)
        self._pad(c, ut, vt - gap - 2, vt - gap, PAD_RGB)
        self._canvas_key = key
        return c

    def _paste_finger(self, c: np.ndarray, look: _GraspLook, ut: int, v_top: int) -> None:
        """Paste a finger whose pad's top surface ends at canvas column ``ut``, row ``v_top``."""
        m, img = look.finger_mask, look.finger
        h, w = m.shape
        r0, c0 = v_top - _TIP_RC[0], ut - _TIP_RC[1]
        rs, cs = max(r0, 0), max(c0, 0)
        re, ce = min(r0 + h, c.shape[0]), min(c0 + w, c.shape[1])
        if rs >= re or cs >= ce:
            return
        sub_m = m[rs - r0:re - r0, cs - c0:ce - c0]
        c[rs:re, cs:ce][sub_m] = img[rs - r0:re - r0, cs - c0:ce - c0][sub_m]

    def _pad(self, c: np.ndarray, ut: int, v0: int, v1: int, rgb) -> None:
        """A strip along the last PAD_LEN_MM of a finger, rows v0..v1 (the skin, its board, a rubber tip)."""
        pad_len = int(round(PAD_LEN_MM * PX_PER_MM))
        rr0, rr1 = max(v0, 0), min(v1, c.shape[0])
        cc0, cc1 = max(ut - pad_len, 0), min(ut + 1, c.shape[1])
        if rr0 < rr1 and cc0 < cc1:
            c[rr0:rr1, cc0:cc1] = rgb

    def _paint_lifted(self, c: np.ndarray, state: CameraState, look: _GraspLook, ut: int, vt: int) -> None:
        """The held layers: along the finger, squeezed between the pads, draped back to the stack."""
        strip, rows = look.lifted, look.lifted_rows
        u_edge, v_table = self._uv(state, state.edge_x, state.table_z)
        held = state.holding
        stack_top = v_table - sum(t * 1000 * PX_PER_MM for t in state.layer_thickness[held:])
        pad_len = int(round(PAD_LEN_MM * PX_PER_MM))
        drape = int(round(DRAPE_MM * PX_PER_MM))
        u_fold = max(int(round(u_edge)), ut - pad_len - int(round(12 * PX_PER_MM)))
        cols = np.arange(max(u_fold, 0), self._cw)
        if cols.size == 0:
            return
        # bottom row of the strip per column: on the pad, rising along the finger
        # to the left, falling to the stack over the drape, then flat on the stack
        slope = np.tan(np.radians(TILT_DEG))
        bottom = np.where(cols < ut - pad_len, vt - (ut - pad_len - cols) * slope, float(vt))
        a = np.clip((cols - ut) / drape, 0.0, 1.0)
        bottom = np.where(cols > ut, vt + a * (stack_top - vt), bottom)
        m = look.margin
        top = np.round(bottom).astype(np.int64) - rows - m
        rr = top[None, :] + np.arange(rows + 2 * m)[:, None]
        part = strip[:, cols]
        ok = (rr >= 0) & (rr < c.shape[0]) & (part[..., 3] > 0)
        cc = np.broadcast_to(cols[None, :], rr.shape)
        c[rr[ok], cc[ok]] = part[..., :3][ok]

    def layout(self, state: CameraState) -> dict:
        """Where things are in this state's frames (px, frame coordinates, before the per-frame shake).

        ``tip``: (u, v) of the lower fingertip's pad edge, where the ReSkin is;
        ``gap``: rows between the pads (the squeezed wad, 0 on bare fingers);
        ``table``: the table's front edge row.
        """
        look = self._grasp_look(state)
        du, dv = look.offset
        u, v = self._uv(state, *state.ee)
        _, vt = self._uv(state, state.edge_x, state.table_z)
        gap = look.pad_rows if state.closed else int(round(OPEN_GAP_MM * PX_PER_MM))
        off_u, off_v = PAD_PX + du, PAD_PX + dv
        return {"tip": (int(round(u)) - off_u, int(round(v)) - off_v), "gap": int(gap),
                "table": int(round(vt)) - off_v}

    def render(self, state: CameraState, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
        """One frame (height, width, 3) uint8 RGB of ``state``; ``out`` is reused if given."""
        look = self._grasp_look(state)
        canvas = self._compose(state, look)
        # a fixed number of draws per frame, so frames do not depend on how a caller batches them
        shake, (su, sv), nr, nc = (rng.random(), rng.integers(-1, 2, 2),
                                   int(rng.integers(0, self._noise.shape[0] - self.height + 1)),
                                   int(rng.integers(0, self._noise.shape[1] - self.width + 1)))
        du, dv = look.offset
        if shake < SHAKE_P:
            du, dv = du + int(su), dv + int(sv)
        r0, c0 = PAD_PX + dv, PAD_PX + du
        view = canvas[r0:r0 + self.height, c0:c0 + self.width]
        if out is None:
            out = np.empty((self.height, self.width, 3), np.uint8)
        # the canvas is clipped to NOISE_MAX..255-NOISE_MAX and the noise is stored
        # mod 256, so this wrapping uint8 add is the exact signed sum
        np.add(view, self._noise[nr:nr + self.height, nc:nc + self.width], out=out)
        return out

    def _noise_bank(self) -> np.ndarray:
        rng = np.random.default_rng([self.seed, 0x5EED])
        n = np.clip(np.round(rng.normal(0, NOISE_STD, (self.height + 64, self.width + 64, 3))),
                    -NOISE_MAX, NOISE_MAX).astype(np.int16)
        return (n % 256).astype(np.uint8)


def _cloth_mm(cloth: str) -> tuple[float, float]:
    """A cloth's uncompressed layer thickness (mm) and compliance, from the world's cloth table."""
    from ..world.cloth import get_cloth

    c = get_cloth(cloth)
    return float(c.thickness_mm), float(c.compliance)


def _tile(tex: np.ndarray, ty: int, tx: int, h: int, w: int) -> np.ndarray:
    """An (h, w) piece of the texture from (ty, tx), wrapping around its edges."""
    th, tw = tex.shape[:2]
    rows = (ty + np.arange(h)) % th
    cols = (tx + np.arange(w)) % tw
    return tex[rows[:, None], cols[None, :]]


def _finger_mask() -> np.ndarray:
    """A finger: a bar of FINGER_W_MM x FINGER_LEN_MM, its pad edge horizontal at the tip, body rising to the left."""
    L, W = FINGER_LEN_MM * PX_PER_MM, FINGER_W_MM * PX_PER_MM
    pad = PAD_LEN_MM * PX_PER_MM
    t = np.radians(TILT_DEG)
    h = int(np.ceil(W + (L - pad) * np.sin(t))) + 2
    w = int(np.ceil(pad + (L - pad) * np.cos(t))) + 2
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    # in sprite coordinates the tip's top corner is at (row h - W - 1, col w - 1)
    tip_r, tip_c = h - int(round(W)) - 1, w - 1
    dx, dy = xx - tip_c, yy - tip_r           # dx <= 0 to the left of the tip, dy > 0 downwards
    flat = (dx >= -pad) & (dx <= 0) & (dy >= 0) & (dy <= W)
    # the body: beyond the pad, going up-left at the tilt, W thick (measured vertically)
    along = -(dx + pad)                        # distance left of the pad's end
    rise = along * np.tan(t)
    body = (along > 0) & (along <= (L - pad) * np.cos(t)) & (dy >= -rise) & (dy <= W - rise)
    return flat | body


_TIP_RC = None  # (row, col) of the pad's tip corner in the finger sprite, set below


def _tip_rc() -> tuple[int, int]:
    W = FINGER_W_MM * PX_PER_MM
    m = _finger_mask()
    return m.shape[0] - int(round(W)) - 1, m.shape[1] - 1


_TIP_RC = _tip_rc()
