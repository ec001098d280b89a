"""A USB webcam through OpenCV (``pip install -e '.[camera]'``: opencv-python-headless).

``cv2`` is imported by :meth:`OpenCVCamera.connect`, so nothing else needs
OpenCV. As LeRobot's ``cameras/opencv`` does, a background thread reads the
camera as fast as it delivers and stamps each frame on arrival (monotonic and
wall clock); :meth:`OpenCVCamera.read` hands over what arrived since the last
call. Frames come out RGB (OpenCV delivers BGR). A camera that stops
delivering (unplugged) is reported ``device_gone`` and reopened once a second
until it is back.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

__all__ = ["OpenCVCamera", "CameraUnavailable", "camera_present"]

#: Failed reads in a row after which the camera counts as gone.
GONE_AFTER_FAILURES = 10
REOPEN_EVERY_S = 1.0


class CameraUnavailable(Exception):
    """The camera cannot be opened; the message is one line for the operator."""


def _device_arg(device: str | int) -> str | int:
    """``"0"`` -> 0 (an index, as OpenCV numbers cameras); a path stays a path."""
    if isinstance(device, int):
        return device
    text = str(device).strip()
    return int(text) if text.isdigit() else text


def camera_present(device: str | int = 0) -> bool:
    """Whether OpenCV can open ``device`` here (for tests and ``status``); never raises."""
    try:
        import cv2
    except ImportError:
        return False
    try:
        cap = cv2.VideoCapture(_device_arg(device))
        ok = bool(cap.isOpened()) and bool(cap.read()[0])
        cap.release()
        return ok
    except Exception:
        return False


class OpenCVCamera:
    """One webcam.

    Parameters
    ----------
    device : str or int
        A V4L2 path (``/dev/v4l/by-id/...`` survives replugging; ``/dev/video0``)
        or an OpenCV index (``0`` or ``"0"``).
    width, height : int
        Requested frame size; the camera may choose another (``actual`` says).
    fps : float
        Requested frame rate.
    max_queue : int
        Frames kept between two ``read`` calls; older ones are dropped (counted).
    """

    def __init__(self, device: str | int = 0, width: int = 640, height: int = 480, fps: float = 30.0,
                 max_queue: int = 64):
        self.device = _device_arg(device)
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.max_queue = int(max_queue)
        self.state = "closed"            # closed | running | device_gone
        self.last_error: str | None = None
        self.actual: dict = {}
        self.frames = self.dropped = self.failures = 0
        self.disconnects = self.reconnects = 0
        self._cv2 = None
        self._cap = None
        self._queue: collections.deque = collections.deque()
        self._lock = threading.Lock()
        self._arrived = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def is_connected(self) -> bool:
        return self.state == "running"

    def __enter__(self) -> "OpenCVCamera":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()

    def connect(self) -> None:
        """Open the camera, ask for the size and rate, start reading. Raises ``CameraUnavailable``."""
        try:
            import cv2
        except ImportError:
            raise CameraUnavailable("the OpenCV camera needs opencv-python-headless: "
                                    "pip install -e '.[camera]'") from None
        self._cv2 = cv2
        self._cap = self._open()
        self.state = "running"
        self._stop.clear()
        self._thread = threading.Thread(target=self._read_loop, name="camera-reader", daemon=True)
        self._thread.start()

    def _open(self):
        cv2 = self._cv2
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            raise CameraUnavailable(f"camera {self.device!r} cannot be opened "
                                    "(plugged in? see `ls /dev/v4l/by-id/`)")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        self.actual = {"width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                       "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                       "fps": float(cap.get(cv2.CAP_PROP_FPS))}
        return cap

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.state = "closed"

    def read(self, timeout: float = 0.01) -> list[tuple[np.ndarray, float, float]]:
        """Frames that arrived since the last call, oldest first: ``(rgb (h, w, 3) uint8, t_mono, t_wall)``.

        Waits up to ``timeout`` seconds when none is waiting.
        """
        if not self._queue:
            self._arrived.wait(timeout)
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
            self._arrived.clear()
        return out

    # -- the reader thread
    def _read_loop(self) -> None:
        fails = 0
        while not self._stop.is_set():
            if self._cap is None:
                if self._stop.wait(REOPEN_EVERY_S):
                    return
                try:
                    self._cap = self._open()
                except CameraUnavailable as exc:
                    self.last_error = str(exc)
                    continue
                except Exception as exc:  # a driver that raises instead of answering False
                    self.last_error = f"camera {self.device!r}: {exc.__class__.__name__}: {exc}"
                    continue
                self.reconnects += 1
                self.state, fails = "running", 0
            try:
                ok, bgr = self._cap.read()
            except Exception as exc:
                ok, bgr = False, None
                self.last_error = f"camera {self.device!r}: {exc.__class__.__name__}: {exc}"
            t_mono, t_wall = time.monotonic(), time.time()
            if not ok or bgr is None or getattr(bgr, "ndim", 0) != 3 or bgr.shape[2] != 3:
                fails += 1
                self.failures += 1
                if fails >= GONE_AFTER_FAILURES and self.state != "device_gone":
                    self.state = "device_gone"
                    self.disconnects += 1
                    self.last_error = f"camera {self.device!r} stopped delivering frames ({fails} failed reads)"
                    self._cap.release()
                    self._cap = None
                elif not ok:
                    self._stop.wait(0.01)
                continue
            fails = 0
            rgb = np.ascontiguousarray(bgr[:, :, ::-1], dtype=np.uint8)
            with self._lock:
                if len(self._queue) >= self.max_queue:
                    self._queue.popleft()
                    self.dropped += 1
                self._queue.append((rgb, t_mono, t_wall))
                self.frames += 1
                self._arrived.set()
