"""The camera: the simulated webcam's picture, its clock, the daemon, the OpenCV backend."""

import sys
import time
import types
from dataclasses import replace

import numpy as np
import pytest

from hw_daemons.camera.render import APPEARANCES, CameraState, Renderer
from hw_daemons.camera.sim import SimulatedCamera
from hw_daemons.world import ManualClock, World


def closed_on(world: World, height: float) -> CameraState:
    """The protocol's grasp at ``height`` (down, slide 4 cm, lift 2 cm, close); the camera's view of it."""
    x0, y0, z0 = world.start
    for x, z in ((x0, z0), (x0, height), (x0 + 0.04, height), (x0 + 0.04, height + 0.02)):
        world.set_ee_position(x, y0, z)
    world.set_gripper_closed(True)
    return CameraState.from_world(world)


def held(state: CameraState, k: int) -> CameraState:
    return replace(state, holding=k)


@pytest.fixture
def gray_state():
    return closed_on(World(seed=3, cloth="gray_towel", clock=ManualClock()), 0.2346)


def wad_pixels(frame, layout):
    u, v = layout["tip"]
    return frame[v - layout["gap"]:v, u - 12:u - 2].reshape(-1, 3).astype(float)


def test_a_frame_is_rgb_of_the_configured_size_and_reproducible(gray_state):
    a = Renderer(320, 240, seed=1).render(gray_state, np.random.default_rng(5))
    b = Renderer(320, 240, seed=1).render(gray_state, np.random.default_rng(5))
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    c = Renderer(320, 240, seed=1).render(gray_state, np.random.default_rng(6))
    assert not np.array_equal(a, c)                         # sensor noise per frame
    assert np.abs(a.astype(int) - c).mean() < 6             # ... but the same picture


def test_the_wad_between_the_pads_grows_with_the_layers_held(gray_state):
    r = Renderer(seed=0)
    gaps = [r.layout(held(gray_state, k))["gap"] for k in (0, 1, 2, 3)]
    assert gaps[0] == 0 and gaps[1] < gaps[2] < gaps[3]
    frame = r.render(held(gray_state, 3), np.random.default_rng(0))
    lay = r.layout(held(gray_state, 3))
    u, v = lay["tip"]
    pad = frame[v:v + 3, u - 12:u - 2].astype(float)
    cloth = wad_pixels(frame, lay)
    assert pad.mean() < 60                                  # the ReSkin pad is dark
    assert cloth.mean() > pad.mean() + 30                   # the cloth between the pads is not


def test_each_cloth_has_its_own_colour_between_the_fingers():
    wad = {}
    for cloth in APPEARANCES:
        world = World(seed=3, cloth=cloth, clock=ManualClock())
        state = held(closed_on(world, 0.2346), 2)
        r = Renderer(seed=0)
        frame = r.render(state, np.random.default_rng(0))
        wad[cloth] = wad_pixels(frame, r.layout(state))
    assert wad["white_towel"].mean() > wad["gray_towel"].mean() + 30
    # the printed stripes: blue next to red, where the towels are one colour
    hue = {c: np.std(p[:, 2] - p[:, 0]) for c, p in wad.items()}
    assert hue["patterned_cloth"] > 3 * max(hue["gray_towel"], hue["white_towel"])


def test_light_and_camera_place_change_from_grasp_to_grasp(gray_state):
    r = Renderer(seed=0)
    rng = np.random.default_rng(0)
    means = [r.render(replace(gray_state, grasp=g), rng).mean() for g in range(8)]
    tips = {r.layout(replace(gray_state, grasp=g))["tip"] for g in range(8)}
    assert np.ptp(means) > 5 and len(tips) > 1


def test_the_simulated_camera_runs_on_the_worlds_clock_and_ignores_how_it_is_read():
    def frames(chunks):
        clock = ManualClock()
        world = World(seed=1, clock=clock)
        cam = SimulatedCamera(world, seed=2, width=160, height=120, fps=50.0)
        out, t = [], []
        for dt in chunks:
            clock.advance(dt)
            b = cam.read()
            out.append(b.frames)
            t.extend(b.t)
        return np.concatenate(out), np.asarray(t)

    f1, t1 = frames([1.0])
    f2, t2 = frames([0.1] * 10)
    assert len(t1) == 51 and np.allclose(np.diff(t1), 0.02)   # t = 0, 0.02, ..., 1.0
    assert np.allclose(t1, t2) and np.array_equal(f1, f2)


def test_the_daemon_drops_frames_it_fell_behind_on_and_counts_them():
    from hw_daemons.camera.daemon import MAX_SIM_BATCH, CameraDaemon

    clock = ManualClock()
    cam = SimulatedCamera(World(seed=0, clock=clock), width=64, height=48)
    d = CameraDaemon(cam, "inproc://cam-drop-pub", "inproc://cam-drop-cmd")
    published = []
    d.publish = lambda arrays, fields, **kw: published.append((arrays, fields))
    clock.advance(1.0)   # 51 frames due at once
    assert d.poll() is True
    arrays, fields = published[-1]
    assert fields["n"] == MAX_SIM_BATCH and arrays["frame"].shape == (MAX_SIM_BATCH, 48, 64, 3)
    assert d.counters["drops"] == 51 - MAX_SIM_BATCH
    assert np.all(np.diff(arrays["t_mono"]) > 0) and arrays["t_mono"][-1] == pytest.approx(1.0)


def test_build_refuses_bad_camera_settings_with_the_key():
    from hw_daemons.camera.daemon import build
    from hw_daemons.config import load_config

    cfg = load_config(sim=True)
    world = World(seed=0, clock=ManualClock())
    assert build(cfg, world=world).source.fps == 50.0
    with pytest.raises(ValueError, match="daemons.camera.width"):   # checked when set (config.py)
        cfg.set("daemons.camera.width", 8)
    cfg = load_config(sim=True)
    with pytest.raises(ValueError, match="simulated world"):
        build(cfg, world=None)
    with pytest.raises(ValueError, match="daemons.camera.backend"):
        cfg.set("daemons.camera.backend", "gopro")


def test_sim_config_puts_the_camera_on_the_simulated_world():
    from hw_daemons.config import load_config

    assert load_config(sim=True)["daemons.camera.backend"] == "sim"
    assert load_config()["daemons.camera.backend"] == "opencv"


# ---------------------------------------------------------------- the OpenCV backend

class FakeCapture:
    """A stand-in for ``cv2.VideoCapture``: BGR frames with the frame number in pixel (0, 0)."""

    def __init__(self, device, fail_after=None, opened=True):
        self.device, self.props, self.n = device, {}, 0
        self.fail_after, self.opened, self.released = fail_after, opened, False

    def isOpened(self):
        return self.opened

    def set(self, prop, value):
        self.props[prop] = value
        return True

    def get(self, prop):
        return self.props.get(prop, 0)

    def read(self):
        time.sleep(0.002)
        if self.fail_after is not None and self.n >= self.fail_after:
            return False, None
        self.n += 1
        bgr = np.zeros((4, 6, 3), np.uint8)
        bgr[..., 0] = 200          # blue, in OpenCV's order
        bgr[0, 0, 1] = self.n % 256
        return True, bgr

    def release(self):
        self.released = True


@pytest.fixture
def fake_cv2(monkeypatch):
    mod = types.SimpleNamespace(CAP_PROP_FRAME_WIDTH=3, CAP_PROP_FRAME_HEIGHT=4, CAP_PROP_FPS=5, opened=[])
    mod.plan = []   # keyword arguments of the next captures opened, in order

    def capture(device):
        cap = FakeCapture(device, **(mod.plan.pop(0) if mod.plan else {}))
        mod.opened.append(cap)
        return cap

    mod.VideoCapture = capture
    monkeypatch.setitem(sys.modules, "cv2", mod)
    return mod


def test_opencv_camera_asks_for_size_and_rate_and_gives_rgb_in_order(fake_cv2):
    from hw_daemons.camera.opencv_camera import OpenCVCamera

    with OpenCVCamera("0", width=6, height=4, fps=30.0) as cam:
        assert fake_cv2.opened[0].device == 0                   # "0" is an index
        assert fake_cv2.opened[0].props == {3: 6, 4: 4, 5: 30.0}
        got = []
        deadline = time.monotonic() + 5
        while len(got) < 5 and time.monotonic() < deadline:
            got += cam.read(timeout=0.05)
    assert len(got) >= 5
    rgb = got[0][0]
    assert rgb.shape == (4, 6, 3) and rgb[1, 1, 2] == 200 and rgb[1, 1, 0] == 0   # BGR -> RGB
    numbers = [int(g[0][0, 0, 1]) for g in got]
    assert numbers == sorted(numbers) and all(b > a for a, b in zip(numbers, numbers[1:]))
    assert all(t2 >= t1 for (_, t1, _), (_, t2, _) in zip(got, got[1:]))


def test_opencv_camera_that_cannot_open_is_a_one_line_error(fake_cv2):
    from hw_daemons.camera.opencv_camera import CameraUnavailable, OpenCVCamera

    fake_cv2.plan.append({"opened": False})
    with pytest.raises(CameraUnavailable, match="/dev/video7.*cannot be opened"):
        OpenCVCamera("/dev/video7").connect()


def test_opencv_camera_unplugged_is_device_gone_then_comes_back(fake_cv2, monkeypatch):
    from hw_daemons.camera import opencv_camera
    from hw_daemons.camera.opencv_camera import OpenCVCamera

    monkeypatch.setattr(opencv_camera, "REOPEN_EVERY_S", 0.05)
    fake_cv2.plan.append({"fail_after": 3})
    cam = OpenCVCamera(0)
    cam.connect()
    try:
        deadline = time.monotonic() + 5
        while cam.disconnects == 0 and time.monotonic() < deadline:
            cam.read(timeout=0.02)
        assert cam.disconnects == 1 and "stopped delivering" in cam.last_error
        while (cam.reconnects == 0 or cam.state != "running") and time.monotonic() < deadline:
            cam.read(timeout=0.02)
        assert cam.reconnects == 1 and cam.state == "running"
        assert cam.read(timeout=0.5)                              # frames again
    finally:
        cam.disconnect()


def test_camera_daemon_mirrors_a_lost_webcam_in_its_heartbeat_state(fake_cv2, monkeypatch):
    from hw_daemons.camera import opencv_camera
    from hw_daemons.camera.daemon import CameraDaemon
    from hw_daemons.camera.opencv_camera import OpenCVCamera

    monkeypatch.setattr(opencv_camera, "REOPEN_EVERY_S", 10.0)
    fake_cv2.plan.append({"fail_after": 2})
    d = CameraDaemon(OpenCVCamera(0), "inproc://cam-gone-pub", "inproc://cam-gone-cmd")
    d.publish = lambda *a, **k: 0
    d.open()
    try:
        deadline = time.monotonic() + 5
        while d.state != "device_gone" and time.monotonic() < deadline:
            d.poll()
        assert d.state == "device_gone" and "stopped delivering" in d.last_error
        assert d.counters["frames"] == 2 and d.health["disconnects"] == 1
    finally:
        d.close()


def test_a_real_webcam_streams_frames():
    from hw_daemons.camera.opencv_camera import OpenCVCamera, camera_present
    from hw_daemons.config import load_config

    device = load_config()["daemons.camera.device"]
    if not camera_present(device):
        pytest.skip(f"no camera at {device} (or OpenCV not installed): the real-webcam check needs one")
    with OpenCVCamera(device) as cam:
        got, deadline = [], time.monotonic() + 5
        while len(got) < 3 and time.monotonic() < deadline:
            got += cam.read(timeout=0.2)
    assert len(got) >= 3 and got[0][0].ndim == 3 and got[0][0].shape[2] == 3
