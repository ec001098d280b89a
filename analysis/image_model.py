"""The image classifier (the paper's baseline): ResNet-18 with a 4-class head on webcam frames.

As in the paper's appendix: a square crop around the sensor (360 x 360 px of
the camera's frame), resized, then random 224 x 224 crops and horizontal flips
for training and the centre crop for testing; Adam, learning rate 1e-3, batch
64, 30 epochs; 11,178,564 trainable parameters. The two sentences of the
paper ("resized to 224 x 224" and "random 224 x 224 crops within the 360 x
360 image") leave no room to crop when read together; we resize the crop to
256 and cut 224 from it, torchvision's recipe for the ImageNet-trained
ResNets the paper fine-tuned (``ImageConfig``; a model file records what it used).

A model owns its preprocessing: :class:`ImageModel` takes raw camera frames
((n, h, w, 3) uint8 RGB) and returns classes, the same way in training,
evaluation and the station. Its file is a safetensors file (tensors and a
JSON metadata string, no pickle: loading it runs no code; docs/classifiers.md).

torch and torchvision are imported inside the functions, so importing this
module (and everything tactile) stays light.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from analysis.classifier import Decision, software_version
from analysis.frames import centre_square

__all__ = ["ImageConfig", "PAPER", "SMALL", "ImageModel", "ImageModelError", "load_image_model",
           "train_image_model", "load_frames", "WindowDecider", "N_PARAMETERS", "resnet18_4", "PRECISIONS"]

LAYER_CLASSES = (0, 1, 2, 3)
#: Trainable parameters of ResNet-18 with a 4-class head (the paper's count).
N_PARAMETERS = 11_178_564
#: ImageNet's channel means and stds: what the pretrained weights expect.
MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
MODEL_KIND = "resnet18"
FORMAT = "singulate-image-model/1"
#: How a loaded model predicts: float32 (as trained), bf16 (checked against float32), or auto
#: (bf16 where the device computes it natively and the check passes, else float32).
PRECISIONS = ("auto", "float32", "bf16")
#: Check frames a trained model file carries (their float32 logits beside them) ...
N_CHECK = 32
#: ... and bf16 is refused when more than this share of them change class (1 of 32, rounded
#: up: ``check_allowed``).
CHECK_MAX_CHANGED = 1 / 32
_CHECK_KEYS = ("check.frames", "check.logits")


class ImageModelError(Exception):
    """A model file or a weights file cannot be used; one line naming the file."""


@dataclass(frozen=True)
class ImageConfig:
    """Preprocessing and training settings (defaults: the paper's).

    Parameters
    ----------
    crop : int
        Side (px of the camera frame) of the square around the sensor; smaller
        frames use their shorter side.
    centre : (u, v) or None
        Pixel of the frame the crop is centred on (None: the frame's centre,
        where the simulated camera is aimed at the sensor).
    resize : int
        The crop is resized to ``resize`` x ``resize`` ...
    size : int
        ... and the network sees ``size`` x ``size`` of it: a random crop in
        training, the centre in testing.
    flip : bool
        Random horizontal flips in training.
    epochs, batch, lr : int, int, float
        Adam with learning rate ``lr``.
    val_fraction : float
        Episodes of each class held out for validation (the split is by episode).
    seed : int
        Seeds the split, the initial weights and the augmentation.
    threads : int
        CPU threads torch may use. One by default: on a shared machine two
        threads wait for each other at every layer (one frame at 112 px took
        a median 293 ms with two threads and 53 ms with one at load 7; an
        idle machine gains from two, ``--threads 2``).
    bf16 : bool
        Train in mixed precision (bfloat16 arithmetic, float32 weights: ``torch.autocast``):
        2.6x faster a frame at 112 px on this machine's CPU (AMX); the paper trained in float32.
    """

    crop: int = 360
    centre: tuple[int, int] | None = None
    resize: int = 256
    size: int = 224
    flip: bool = True
    epochs: int = 30
    batch: int = 64
    lr: float = 1e-3
    val_fraction: float = 0.2
    seed: int = 0
    threads: int = 1
    bf16: bool = False

    def check(self) -> "ImageConfig":
        if not 0 < self.size <= self.resize:
            raise ValueError(f"image size {self.size} must be in 1..resize ({self.resize})")
        if self.crop < 16 or self.resize < 16:
            raise ValueError(f"crop {self.crop} and resize {self.resize} must be >= 16 px")
        for name in ("epochs", "batch", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        return self

    def preprocessing(self) -> dict:
        """What a model file records: everything that turns a frame into the network's input."""
        return {"crop": self.crop, "centre": None if self.centre is None else list(self.centre),
                "resize": self.resize, "size": self.size, "mean": list(MEAN), "std": list(STD)}


#: The paper's settings.
PAPER = ImageConfig()
#: A small configuration for tests and quick tries: 64 px input, 3 epochs, batch 16.
SMALL = ImageConfig(resize=72, size=64, epochs=3, batch=16)


def resnet18_4():
    """torchvision's ResNet-18, its last layer replaced by 4 outputs (0-3 layers)."""
    import torch.nn as nn
    from torchvision.models import resnet18

    net = resnet18(weights=None)
    net.fc = nn.Linear(net.fc.in_features, len(LAYER_CLASSES))
    return net


def _device(device: str | None):
    import torch

    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError as exc:
        raise ValueError(f"device {device!r}: {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: no CUDA GPU here")
    return dev


class ImageModel:
    """A trained image classifier: raw frames in, layer counts out.

    Build it with :func:`train_image_model` or :func:`load_image_model`.
    ``predict(frames)`` gives one class per frame, ``decide(frames)`` the
    window decision (the mode, ties to the fewest layers, as the tactile
    model's), ``window()`` a :class:`WindowDecider` that classifies frames
    as they arrive (every frame of the window counts).
    """

    kind = MODEL_KIND

    def __init__(self, net, config: ImageConfig, metadata: dict | None = None, device: str | None = None,
                 check: tuple[np.ndarray, np.ndarray] | None = None):
        import torch

        self.config = config.check()
        self.metadata = dict(metadata or {})
        self.device = _device(device)
        torch.set_num_threads(self.config.threads)
        self.net = net.to(self.device).eval()
        # (prepared frames (n, 3, resize, resize) uint8, their float32 logits (n, 4)): what a bf16
        # model must reproduce (``use_precision``); saved with the model, None for an old file
        self.check = check
        self.precision, self.precision_note = "float32", "float32"
        self._fast = None          # the bf16 network (batch norms folded, channels last) or None
        self.classes = np.asarray(LAYER_CLASSES, np.int64)
        self._lock = threading.Lock()

    # -------------------------------------------------------------- precision
    def use_precision(self, precision: str = "auto", source: str = "the model") -> str:
        """Predict in ``precision`` (``PRECISIONS``) when the check allows it; returns the one line
        that says what was chosen (also ``precision_note``).

        bf16 folds the batch norms into the convolutions, casts the network to bfloat16 and runs
        it channels-last (AMX / AVX-512 BF16 on a CPU, tensor cores on a GPU): 4x faster a
        frame than float32 here. Its logits round differently, so it is used only when the
        classes it gives the model's check frames are the float32 classes recorded in the file
        for all but ``CHECK_MAX_CHANGED`` of them; otherwise (or without check frames) the model
        stays float32 and the line says why. ``auto`` asks for bf16 only where the device
        computes it natively. Training and evaluation always use the float32 network.
        """
        if precision not in PRECISIONS:
            raise ValueError(f"image precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
        self.precision, self._fast = "float32", None
        native = _native_bf16(self.device)
        if precision == "float32" or (precision == "auto" and not native):
            why = "" if precision == "float32" else f" (bf16 not native on this {self.device.type.upper()})"
            self.precision_note = f"float32{why}"
            return self.precision_note
        if self.check is None:
            self.precision_note = (f"float32 (bf16 refused: {source} has no check frames to compare "
                                   "with float32; retrain it to use bf16)")
            return self.precision_note
        frames, logits = self.check
        fast = _bf16_network(self.net)
        got = self._predict_logits(fast, frames)
        changed = int(np.sum(got.argmax(1) != logits.argmax(1)))
        allowed = check_allowed(len(frames))
        diff = float(np.max(np.abs(got - logits))) if len(frames) else 0.0
        if changed > allowed:
            self.precision_note = (f"float32 (bf16 refused: it changes the class of {changed} of "
                                   f"{len(frames)} check frames of {source}, at most {allowed} allowed)")
            return self.precision_note
        self.precision, self._fast = "bf16", fast
        self.precision_note = (f"bf16{'' if native else ' (emulated: slower than native)'}: "
                               f"{len(frames) - changed} of {len(frames)} check frames agree with "
                               f"float32 (largest logit change {diff:.3g})")
        return self.precision_note

    @property
    def bf16(self) -> bool:
        return self.precision == "bf16"

    def _predict_logits(self, net, prepared: np.ndarray, batch: int = 32) -> np.ndarray:
        import torch

        out = []
        with self._lock, torch.inference_mode():
            for i in range(0, len(prepared), batch):
                x = self._input(prepared[i:i + batch])
                if net is not self.net:      # the bf16 network takes bfloat16, channels last
                    x = x.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
                out.append(net(x).float().cpu().numpy())
        return np.concatenate(out) if out else np.empty((0, len(LAYER_CLASSES)), np.float32)

    @property
    def n_parameters(self) -> int:
        return int(sum(p.numel() for p in self.net.parameters() if p.requires_grad))

    # -------------------------------------------------------------- preprocessing
    def prepare(self, frames) -> np.ndarray:
        """Crop around the sensor and resize: (n, h, w, 3) uint8 frames -> (n, 3, resize, resize) uint8."""
        return prepare_frames(frames, self.config)

    def _input(self, prepared, train: bool = False, generator=None):
        """The network's input from prepared frames: a random (train) or the centre crop, normalized."""
        return network_input(prepared, self.config, self.device, train, generator)

    # -------------------------------------------------------------- prediction
    def predict(self, frames, batch: int = 32) -> np.ndarray:
        """Class (layers pinched) of each frame in ``frames`` (n, h, w, 3) uint8."""
        prepared = self.prepare(frames)
        return self.predict_prepared(prepared, batch)

    def predict_prepared(self, prepared: np.ndarray, batch: int = 32) -> np.ndarray:
        net = self._fast if self._fast is not None else self.net
        return self.classes[self._predict_logits(net, prepared, batch).argmax(1)]

    def decide(self, frames) -> Decision:
        """The window decision: mode of the per-frame predictions (ties: fewest layers)."""
        pred = self.predict(frames)
        if pred.size == 0:
            raise ValueError("decide: the window holds no frames")
        return _decision(pred)

    def window(self, max_batch: int = 4) -> "WindowDecider":
        """A decider that classifies frames while the window is still open (see :class:`WindowDecider`)."""
        return WindowDecider(self, max_batch)

    # -------------------------------------------------------------- file
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as safetensors: the network's state dict plus JSON metadata."""
        from safetensors.torch import save_file

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {**self.metadata, "format": FORMAT, "kind": self.kind, "classes": list(LAYER_CLASSES),
                "preprocessing": self.config.preprocessing(), "n_parameters": self.n_parameters}
        state = {k: v.detach().to("cpu").contiguous() for k, v in self.net.state_dict().items()}
        if self.check is not None:
            import torch

            state["check.frames"] = torch.from_numpy(np.ascontiguousarray(self.check[0]))
            state["check.logits"] = torch.from_numpy(np.ascontiguousarray(self.check[1], np.float32))
            meta["check"] = {"n": int(len(self.check[0])), "max_changed": CHECK_MAX_CHANGED}
        tmp = path.with_name(path.name + ".tmp")
        save_file(state, str(tmp), metadata={"singulate": json.dumps(meta, sort_keys=True)})
        os.replace(tmp, path)  # readers never see a half-written model
        self.metadata = meta
        return path


def check_allowed(n: int) -> int:
    """Check frames that may change class in bf16 out of ``n``: ``CHECK_MAX_CHANGED`` of them rounded
    up, so one near-tie (the float32 top two within bf16's rounding) does not refuse bf16 for a model
    with fewer than 32 check frames, but never more than a quarter (1-3 frames forgive none)."""
    return min(math.ceil(n * CHECK_MAX_CHANGED - 1e-9), n // 4)


def _native_bf16(device) -> bool:
    """Whether ``device`` computes bfloat16 in hardware (else torch emulates it, slower than float32)."""
    import torch

    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def _bf16_network(net):
    """An inference copy of ``net``: batch norms folded into the convolutions (torch.fx), bfloat16
    weights, channels-last (measured: twice as fast as autocast, which re-casts every weight
    at every call)."""
    import torch
    from torch.fx.experimental.optimization import fuse

    return fuse(net.eval()).to(torch.bfloat16).to(memory_format=torch.channels_last).eval()


def _decision(pred: np.ndarray) -> Decision:
    counts = np.bincount(pred, minlength=len(LAYER_CLASSES))
    return Decision(int(np.argmax(counts)), tuple(int(c) for c in counts), pred)


def prepare_frames(frames, config: ImageConfig) -> np.ndarray:
    """The deterministic part of the preprocessing (crop around the sensor, resize), uint8 in and out."""
    import torch
    from torchvision.transforms.v2 import functional as F

    frames = np.asarray(frames)
    if frames.ndim == 3:
        frames = frames[None]
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3:
        raise ValueError(f"frames must be (n, h, w, 3) uint8 RGB, got {frames.shape} {frames.dtype}")
    x = torch.from_numpy(np.ascontiguousarray(centre_square(frames, config.crop, config.centre))).permute(0, 3, 1, 2)
    x = F.resize(x, [config.resize, config.resize], antialias=True)
    return x.contiguous().numpy()


def load_frames(logs_dir, config: ImageConfig, cloth: str | None = None, every: int = 1):
    """The logs' labelled episodes as this configuration's prepared frames (``analysis.frames.FrameSet``):
    each episode's square around ``config.centre`` cut from whatever the station stored (a whole
    frame, or a crop and its origin; ``analysis.frames.CropError`` when it is not inside), then
    resized: the same picture the classifier gets from a live frame. Training, evaluation and the
    bootstraps read frames through this."""
    from analysis.frames import load_frame_set

    # the square is cut here, so prepare's own crop of it keeps all of it (its side is the
    # square's) and its centre (camera-frame pixels) must not move it again
    square_only = replace(config, centre=None)
    return load_frame_set(logs_dir, cloth=cloth, every=every, square=(config.crop, config.centre),
                          prepare=lambda f: prepare_frames(f, square_only))


def network_input(prepared, config: ImageConfig, device, train: bool = False, generator=None):
    """Float input (n, 3, size, size) on ``device``: random crops and flips in training, else the centre."""
    import torch
    from torchvision.transforms.v2 import functional as F

    x = torch.as_tensor(np.asarray(prepared))
    s, r = config.size, config.resize
    if train:
        # per frame its own crop and flip (transforms.v2's RandomCrop / RandomHorizontalFlip, drawn
        # from our generator so a seed repeats a training run)
        offs = torch.randint(0, r - s + 1, (len(x), 2), generator=generator)
        flips = torch.rand(len(x), generator=generator) < 0.5 if config.flip else torch.zeros(len(x), dtype=torch.bool)
        parts = []
        for i in range(len(x)):
            t, left = int(offs[i, 0]), int(offs[i, 1])
            img = x[i, :, t:t + s, left:left + s]
            parts.append(F.horizontal_flip(img) if flips[i] else img)
        x = torch.stack(parts)
    else:
        x = F.center_crop(x, [s, s])
    x = F.to_dtype(x.to(device), torch.float32, scale=True)
    return F.normalize(x, list(MEAN), list(STD))


# ---------------------------------------------------------------- the window, frame by frame

class WindowDecider:
    """Classifies a decision window's frames as they arrive, on a worker thread.

    ``add(frames, t_mono)`` while the window is open (e.g. from the camera
    recorder's thread); ``decide(t0, t1)`` after it closed returns the mode over
    every frame added with ``t0 <= t < t1`` (all frames added without times
    count). Every frame of the window counts: the worker classifies in batches
    of whatever is pending (up to ``max_batch``), so a classifier that keeps up
    with the camera has at most the last batch left when the window closes,
    and the decision waits only for that (``bench/bench_image.py`` measures the
    latency). One window per decider; ``close()`` (or ``decide``) ends the worker.
    """

    STALL_SLICE_S = 1.0

    def __init__(self, model: ImageModel, max_batch: int = 4):
        self.model, self.max_batch = model, int(max_batch)
        self._pending: list[tuple[np.ndarray, float]] = []
        self._done: list[tuple[np.ndarray, np.ndarray]] = []   # (times, predictions) per batch
        self._cv = threading.Condition()
        self._closed = False
        self._busy = 0                 # frames in the batch being classified
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="image-window", daemon=True)
        self._thread.start()

    def add(self, frames, t_mono=None) -> None:
        """Frames (n, h, w, 3) uint8 (or one frame) and their times (n,) on the camera's clock."""
        frames = np.asarray(frames)
        if frames.ndim == 3:
            frames = frames[None]
        times = np.full(len(frames), np.nan) if t_mono is None else np.asarray(t_mono, np.float64).reshape(-1)
        if len(times) != len(frames):
            raise ValueError(f"{len(frames)} frames but {len(times)} times")
        with self._cv:
            if self._closed:
                raise RuntimeError("this window is decided already")
            self._pending.extend(zip(frames, times))
            self._cv.notify()

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._pending and not self._closed:
                    self._cv.wait()
                if not self._pending and self._closed:
                    return
                take = self._pending[:self.max_batch]
                del self._pending[:self.max_batch]
                self._busy = len(take)
            try:
                pred = self.model.predict(np.stack([f for f, _ in take]))
            except BaseException as exc:  # handed to decide()
                pred = None
                self.error = exc
            with self._cv:
                if pred is not None:
                    self._done.append((np.array([t for _, t in take]), pred))
                self._busy = 0
                self._cv.notify_all()

    def decide(self, t0: float | None = None, t1: float | None = None,
               timeout: float | None = None) -> Decision:
        """The mode over the window's frames (``t0 <= t < t1``; every frame added when not given),
        once all are classified.

        ``TimeoutError`` when no batch was classified for ``timeout`` s: a classifier that is slow
        (a loaded machine, float32 on a small CPU) is waited for as long as it keeps classifying,
        and only a stuck one gives up. The stall is counted in slices of at most ``STALL_SLICE_S``,
        each counting no more than its length, so time the process did not run (stopped with
        SIGSTOP, the machine suspended) is not taken for a stuck classifier."""
        stalled = 0.0
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            done = len(self._done)
            while (self._pending or self._busy) and self.error is None:
                if timeout is not None and stalled >= timeout:
                    raise TimeoutError(f"no frame classified for {timeout:g} s "
                                       f"({len(self._pending) + self._busy} frames waiting)")
                step = self.STALL_SLICE_S if timeout is None else min(self.STALL_SLICE_S, timeout - stalled)
                t = time.monotonic()
                self._cv.wait(step)
                if len(self._done) != done:
                    done, stalled = len(self._done), 0.0
                else:
                    stalled += min(time.monotonic() - t, step)
            if self.error is not None:
                raise self.error
            times = np.concatenate([t for t, _ in self._done]) if self._done else np.empty(0)
            pred = np.concatenate([p for _, p in self._done]) if self._done else np.empty(0, np.int64)
        keep = np.ones(len(pred), bool)
        if t0 is not None:
            keep &= np.isnan(times) | (times >= t0)
        if t1 is not None:
            keep &= np.isnan(times) | (times < t1)
        pred = pred[keep]
        if pred.size == 0:
            raise ValueError("decide: the window holds no frames")
        return _decision(pred)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._pending.clear()
            self._cv.notify_all()


# ---------------------------------------------------------------- files

def read_metadata(path: str | os.PathLike) -> dict:
    """A model file's metadata (training, validation confusion) without torch or the weights."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise ImageModelError(f"{path}: no such model file")
    try:
        with safe_open(str(path), framework="numpy") as f:
            raw = (f.metadata() or {}).get("singulate")
        meta = json.loads(raw)
    except (SafetensorError, OSError, TypeError, ValueError) as exc:
        raise ImageModelError(f"{path}: not an image model file ({exc.__class__.__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ImageModelError(f"{path}: not a {FORMAT} file")
    return meta


def load_image_model(path: str | os.PathLike, device: str | None = None,
                     precision: str = "float32") -> ImageModel:
    """Load a model file written by :meth:`ImageModel.save` (safetensors: no code runs).

    ``precision`` (``PRECISIONS``): see :meth:`ImageModel.use_precision`; bf16 that does not
    pass the check is refused and the model predicts in float32 (``precision_note`` says why).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"image precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    path = Path(path)
    if not path.is_file():
        raise ImageModelError(f"{path}: no such model file")
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("singulate")
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ImageModelError(f"{path}: not an image model file ({exc})") from None
    try:
        meta = json.loads(raw)
    except (TypeError, ValueError):
        raise ImageModelError(f"{path}: safetensors file without singulate metadata") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("kind") != MODEL_KIND:
        raise ImageModelError(f"{path}: format {meta.get('format') if isinstance(meta, dict) else None!r}, "
                              f"expected {FORMAT!r}")
    pre = meta.get("preprocessing") or {}
    try:
        centre = pre.get("centre")
        config = ImageConfig(crop=int(pre["crop"]), centre=None if centre is None else tuple(int(v) for v in centre),
                             resize=int(pre["resize"]), size=int(pre["size"])).check()
    except (KeyError, TypeError, ValueError) as exc:
        raise ImageModelError(f"{path}: bad preprocessing metadata ({exc})") from None
    check = None
    if all(k in state for k in _CHECK_KEYS):
        frames, logits = state.pop("check.frames").numpy(), state.pop("check.logits").numpy()
        if (frames.dtype != np.uint8 or frames.shape[1:] != (3, config.resize, config.resize)
                or logits.shape != (len(frames), len(LAYER_CLASSES))):
            raise ImageModelError(f"{path}: check frames {tuple(frames.shape)} / logits {tuple(logits.shape)} "
                                  f"do not fit the preprocessing ({config.resize} px)")
        check = (frames, logits.astype(np.float32))
    for k in _CHECK_KEYS:
        state.pop(k, None)
    net = resnet18_4()
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise ImageModelError(f"{path}: weights do not fit ResNet-18 with 4 classes ({first})") from None
    model = ImageModel(net, config, meta, device, check=check)
    model.use_precision(precision, source=path.name)
    return model


def load_pretrained(net, path: str | os.PathLike) -> dict:
    """ImageNet weights from a local file in torchvision's format (``resnet18-f37072fd.pth``).

    Every layer but the last is taken; the 1000-class ``fc`` is left out (the
    head is new). Loaded with ``torch.load(weights_only=True)``: tensors only,
    no code. Returns what was loaded.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise ImageModelError(f"--pretrained {path}: no such file (nothing is downloaded; give torchvision's "
                              "resnet18-f37072fd.pth)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several unrelated types for a bad file
        raise ImageModelError(f"--pretrained {path}: not a torch weights file ({exc.__class__.__name__})") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ImageModelError(f"--pretrained {path}: holds a {type(state).__name__}, not a state dict")
    body = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = {k for k in net.state_dict() if not k.startswith("fc.")}
    missing, unexpected = sorted(own - set(body)), sorted(set(body) - own)
    if missing or unexpected:
        raise ImageModelError(f"--pretrained {path}: not ResNet-18 weights (missing {missing[:3]}, "
                              f"unexpected {unexpected[:3]})")
    try:
        net.load_state_dict(body, strict=False)
    except RuntimeError as exc:
        raise ImageModelError(f"--pretrained {path}: {str(exc).splitlines()[0]}") from None
    return {"file": str(path), "layers": len(body)}


# ---------------------------------------------------------------- training

@dataclass
class TrainReport:
    """What :func:`train_image_model` did: the split, each epoch's losses, the validation result."""

    train_episodes: list[str]
    val_episodes: list[str]
    history: list[dict] = field(default_factory=list)
    val_confusion: list | None = None
    val_balanced_accuracy: float | None = None
    pretrained: dict | None = None
    device: str = "cpu"
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def split_episodes(episode_labels: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Validation episodes: ``fraction`` of each class's (at least one of a class with two or more)."""
    rng = np.random.default_rng(seed)
    val = []
    for c in np.unique(episode_labels):
        eps = np.flatnonzero(episode_labels == c)
        k = int(round(fraction * len(eps)))
        if fraction > 0 and len(eps) >= 2:
            k = min(max(k, 1), len(eps) - 1)
        val.extend(rng.permutation(eps)[:k].tolist())
    return np.sort(np.asarray(val, np.int64))


def confusion(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """Row-normalized confusion (rows true 0-3, columns predicted); NaN rows for absent classes."""
    m = np.zeros((len(LAYER_CLASSES), len(LAYER_CLASSES)))
    np.add.at(m, (y_true, y_pred), 1)
    with np.errstate(invalid="ignore"):
        return m / m.sum(axis=1, keepdims=True)


def balanced_accuracy(conf: np.ndarray) -> float:
    return float(np.nanmean(np.diagonal(conf)))


def train_image_model(frame_set, config: ImageConfig = PAPER, pretrained: str | os.PathLike | None = None,
                      device: str | None = None, progress: Callable[[dict], None] | None = None,
                      stop: threading.Event | None = None) -> tuple[ImageModel, TrainReport]:
    """Train ResNet-18 on a :class:`analysis.frames.FrameSet` whose frames are already ``prepare``-d.

    The validation episodes (``config.val_fraction`` of each class) are never
    trained on; after each epoch ``progress`` gets ``{"epoch", "train_loss",
    "val_loss", "val_balanced_accuracy", "seconds"}``. ``stop`` (set from
    another thread) ends training after the current batch; the model as it is
    then is returned. At the end the batch norms' statistics are recomputed
    with the final weights (:func:`recalibrate_batch_norm`) and the validation
    score the report and the file give is the model's after that.
    """
    import torch
    import torch.nn.functional as nnF

    config = config.check()
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    dev = _device(device)
    x_all = np.asarray(frame_set.frames)
    if x_all.ndim != 4 or x_all.shape[1] != 3 or x_all.shape[2] != config.resize:
        raise ValueError(f"frames must be prepared to (n, 3, {config.resize}, {config.resize}), got {x_all.shape}")
    val_eps = split_episodes(frame_set.episode_labels, config.val_fraction, config.seed)
    is_val = np.isin(frame_set.groups, val_eps)
    tr, va = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    if tr.size == 0:
        raise ValueError("no training frames left after the validation split")
    net = resnet18_4()
    loaded = load_pretrained(net, pretrained) if pretrained is not None else None
    model = ImageModel(net, config, device=str(dev))
    opt = torch.optim.Adam(model.net.parameters(), lr=config.lr)
    labels = torch.as_tensor(frame_set.labels)
    report = TrainReport([frame_set.episode_keys[i] for i in np.setdiff1d(np.arange(frame_set.n_episodes), val_eps)],
                         [frame_set.episode_keys[i] for i in val_eps], pretrained=loaded, device=str(dev))
    t_start = time.monotonic()
    for epoch in range(1, config.epochs + 1):
        t0 = time.monotonic()
        model.net.train()
        order = tr[torch.randperm(len(tr), generator=gen).numpy()]
        loss_sum, seen = 0.0, 0
        for i in range(0, len(order), config.batch):
            if stop is not None and stop.is_set():
                break
            idx = order[i:i + config.batch]
            x = model._input(x_all[idx], train=True, generator=gen)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=config.bf16):
                logits = model.net(x)
            loss = nnF.cross_entropy(logits.float(), labels[idx].to(dev))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_sum, seen = loss_sum + float(loss.detach()) * len(idx), seen + len(idx)
        model.net.eval()
        row = {"epoch": epoch, "train_loss": loss_sum / max(1, seen),
               "val_loss": None, "val_balanced_accuracy": None}
        if va.size:
            vl, pred = _evaluate(model, x_all[va], labels[va])
            conf = confusion(frame_set.labels[va], pred)
            row.update(val_loss=vl, val_balanced_accuracy=balanced_accuracy(conf))
            report.val_confusion = [[None if v != v else float(v) for v in r] for r in conf]
            report.val_balanced_accuracy = row["val_balanced_accuracy"]
        row["seconds"] = time.monotonic() - t0
        report.history.append(row)
        if progress is not None:
            progress(row)
        if stop is not None and stop.is_set():
            break
    if not (stop is not None and stop.is_set()):      # stopped: nothing is saved anyway
        recalibrate_batch_norm(model, x_all[tr])
    if va.size:             # the score of the model as it is saved
        _, pred = _evaluate(model, x_all[va], labels[va])
        conf = confusion(frame_set.labels[va], pred)
        report.val_confusion = [[None if v != v else float(v) for v in r] for r in conf]
        report.val_balanced_accuracy = balanced_accuracy(conf)
    report.seconds = time.monotonic() - t_start
    pick = check_frames(frame_set.labels, va if va.size else tr, config.seed)
    model.check = (x_all[pick], model._predict_logits(model.net, x_all[pick]))
    model.metadata = {"software_version": software_version(), "created": time.time(),
                      "training": {**frame_set.summary(), "train_episodes": report.train_episodes,
                                   "val_episodes": report.val_episodes, "epochs": len(report.history),
                                   "batch": config.batch, "lr": config.lr, "flip": config.flip,
                                   "bf16": config.bf16, "batch_norm": "recalibrated",
                                   "seed": config.seed, "pretrained": loaded, "seconds": round(report.seconds, 1),
                                   "history": report.history},
                      "val": {"confusion": report.val_confusion, "classes": list(LAYER_CLASSES),
                              "balanced_accuracy": report.val_balanced_accuracy}}
    return model, report


def recalibrate_batch_norm(model: ImageModel, prepared: np.ndarray, batch: int = 64) -> None:
    """Recompute the batch norms' running statistics with the final weights, over ``prepared``
    (the training frames, as the network sees them at test time: centre crops).

    During training they are a moving average (momentum 0.1) of the batches' statistics under
    weights that Adam keeps moving; after a short run from scratch they can lag the final
    weights so far that the model in eval mode says one class for everything (a bootstrap
    model: validation balanced accuracy 0.28 with its training statistics, 0.97 with
    recomputed ones, 7 s here). One pass without gradients, each norm averaging every batch."""
    import torch

    norms = [m for m in model.net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms or len(prepared) < 2:       # nothing to average: keep what training left
        return
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None                 # a cumulative average over the pass
    model.net.train()
    try:
        with torch.no_grad():
            for i in range(0, len(prepared), batch):
                if len(prepared[i:i + batch]) > 1:      # one frame has no batch statistics
                    model.net(model._input(prepared[i:i + batch]))
    finally:
        for m, momentum in zip(norms, momenta):
            m.momentum = momentum
        model.net.eval()


def check_frames(labels: np.ndarray, candidates: np.ndarray, seed: int, n: int = N_CHECK) -> np.ndarray:
    """Up to ``n`` of ``candidates`` (frame indices; validation frames, else training ones) for the
    bf16 check, as many of each class as there are, drawn with ``seed``."""
    rng = np.random.default_rng(seed + 1)
    per = [rng.permutation(candidates[labels[candidates] == c]) for c in LAYER_CLASSES]
    pick = []
    for i in range(max((len(p) for p in per), default=0)):      # round robin over the classes
        pick.extend(int(p[i]) for p in per if i < len(p))
    return np.sort(np.asarray(pick[:n], np.int64))


def _evaluate(model: ImageModel, prepared: np.ndarray, labels, batch: int = 64) -> tuple[float, np.ndarray]:
    import torch
    import torch.nn.functional as nnF

    total, preds = 0.0, []
    with torch.inference_mode():
        for i in range(0, len(prepared), batch):
            logits = model.net(model._input(prepared[i:i + batch]))
            total += float(nnF.cross_entropy(logits, labels[i:i + batch].to(model.device), reduction="sum"))
            preds.append(logits.argmax(1).cpu().numpy())
    return total / len(prepared), np.concatenate(preds)


def with_overrides(config: ImageConfig, **kw) -> ImageConfig:
    """``config`` with the given settings changed (``None`` keeps the setting)."""
    return replace(config, **{k: v for k, v in kw.items() if v is not None}).check()
