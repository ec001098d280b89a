"""Camera frames beside a session log: one file per episode or attempt, referenced by its record.

Frames are too big for the log's JSON lines (0.9 MB a 640 x 480 frame), so
they go into ``<session>/frames/<name>.npz`` (numpy's zip of arrays, no
pickle: ``frame`` (n, h, w, 3) uint8 RGB and ``t_mono`` (n,) float64), and the
record that owns them (an ``episode``, an ``attempt``) carries a reference::

    "frames": {"file": "frames/<name>.npz", "n": 8, "shape": [360, 360, 3], "sha256": "...",
               "crop": {"side": 360, "of": [480, 640], "origin": [140, 60]}}

What is stored is the writer's choice (the station's: ``[daemons.camera]
record_crop`` and ``record_compress``); readers get whatever was stored, so
old files read as before. ``crop=360`` keeps the square around the sensor
that the image classifier crops anyway (``analysis.image_model``: the paper's
360 x 360 around the sensor; ``centre``, default the frame's centre): 0.42 of a
640 x 480 frame. ``origin`` is the (u, v) pixel of the camera's frame at the
stored crop's top-left corner (a crop written before it was recorded was
centred). Training and evaluation read the classifier's own square out of
what was stored (``load_frame_set(square=...)``, :func:`classifier_square`):
the same pixels it crops from a live frame, wherever the sensor is, or a
one-line :class:`CropError` naming the file and the centre when the stored
frames do not hold that square. ``compress=True`` deflates the file (level
1): a camera's noisy frames shrink only to ~0.6 of their size, at a CPU cost
between two grasps, so it is off by default.

An attempt's frames show the gripper's height, so while its trial is sealed
they are too: ``write_frames(..., seal=(secret, label))`` encrypts the file
with the trial's secret (``analysis.allocation.seal_bytes``; the reference,
inside the attempt's sealed fields, says ``"sealed": true``), and
``read_frames(..., secret=...)`` opens it once the experiment's end revealed
the secret. File names are random, so a name tells nothing either.

Crash-safe like the log: :func:`write_frames` writes to a temporary name,
fsyncs, renames and fsyncs the folder *before* the caller appends the record,
so a record never points to a file that is not whole on disk. A crash between
the two leaves an unreferenced file (harmless; ``orphans`` lists them); a
file that is missing, changed or truncated later is a problem the reader
names (:class:`FramesError`), never a crash.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["FRAMES_DIR", "FramesError", "CropError", "write_frames", "read_frames", "orphans",
           "FrameSet", "load_frame_set", "centre_square", "classifier_square", "stored_origin"]

FRAMES_DIR = "frames"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,120}$")
#: A reference may hold at most this many frames (a 10 s episode at 60 frames/s).
MAX_FRAMES = 600
#: The smallest crop a writer may keep (px).
MIN_CROP = 16


class FramesError(Exception):
    """A frames file cannot be written or read as its reference says; one line for the operator."""


class CropError(FramesError):
    """The stored frames do not hold the square the image classifier crops (a setting mismatch,
    not a damaged file: reading refuses rather than leave the episode out)."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: The first bytes of a sealed frames file (then the sealed npz: ``analysis.allocation.seal_bytes``).
SEALED_MAGIC = b"SINGULATE-SEALED-FRAMES/1\n"


def centre_square(frames: np.ndarray, side: int, centre: tuple[int, int] | None = None) -> np.ndarray:
    """The ``side`` x ``side`` square of (n, h, w, 3) frames around ``centre`` (u, v; default the
    frame's centre), moved inside the frame; a frame smaller than ``side`` gives its shorter side.
    The image classifier's crop (``analysis.image_model.prepare_frames``) is this one."""
    left, top, side = _square(frames.shape[1], frames.shape[2], side, centre)
    return frames[:, top:top + side, left:left + side]


def _square(h: int, w: int, side: int, centre) -> tuple[int, int, int]:
    """(left, top, side) of ``centre_square`` in an h x w frame."""
    side = min(int(side), h, w)
    cu, cv = (w // 2, h // 2) if centre is None else (int(centre[0]), int(centre[1]))
    return int(np.clip(cu - side // 2, 0, w - side)), int(np.clip(cv - side // 2, 0, h - side)), side


def stored_origin(ref: dict, where: str = "frames") -> tuple[int, int, int, int]:
    """Where a reference's stored frames sit in the camera's frame: ``(u0, v0, h, w)``, the (u, v)
    of their top-left pixel and the whole frame's size. Whole frames: (0, 0, their size); a crop
    without ``origin`` (written before it was recorded) was the square around the frame's centre."""
    crop = ref.get("crop")
    h, w = (int(d) for d in ref["shape"][:2])
    if crop is None:
        return 0, 0, h, w
    try:
        fh, fw = (int(d) for d in crop["of"])
        if "origin" in crop:
            u0, v0 = (int(d) for d in crop["origin"])
        else:
            u0, v0, _ = _square(fh, fw, int(crop["side"]), None)
    except (KeyError, TypeError, ValueError):
        raise FramesError(f"{where}: frames crop {crop!r} is not {{side, of: [h, w], origin: [u, v]}}") from None
    return u0, v0, fh, fw


def classifier_square(frames: np.ndarray, ref: dict, side: int, centre: tuple[int, int] | None = None,
                      where: str = "frames") -> np.ndarray:
    """The image classifier's square (``centre_square(whole, side, centre)``, ``centre`` in the
    camera frame's pixels) out of frames stored as ``ref`` says (a whole frame, or a crop and its
    origin): the same pixels it crops from a live frame. Raises :class:`CropError` naming
    ``where`` and the centre when the stored frames do not hold the whole square."""
    u0, v0, fh, fw = stored_origin(ref, where)
    left, top, side = _square(fh, fw, side, centre)
    h, w = frames.shape[1:3]
    if not (u0 <= left and left + side <= u0 + w and v0 <= top and top + side <= v0 + h):
        around = "the frame's centre" if centre is None else f"centre ({int(centre[0])}, {int(centre[1])})"
        raise CropError(f"{where}: the image classifier's {side} px square around {around} "
                        f"(u {left}..{left + side}, v {top}..{top + side}) is not inside the stored "
                        f"{w} x {h} px crop at ({u0}, {v0}) of the {fw} x {fh} frame: record whole frames "
                        "([daemons.camera] record_crop = 0) or around the sensor")
    return frames[:, top - v0:top - v0 + side, left - u0:left - u0 + side]


def _savez(f, frames: np.ndarray, t_mono: np.ndarray, compress: bool) -> None:
    if not compress:
        np.savez(f, frame=frames, t_mono=t_mono)
        return
    # np.savez_compressed deflates at level 6: 3x slower than level 1 for the same ~0.6
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for key, array in (("frame", frames), ("t_mono", t_mono)):
            with z.open(f"{key}.npy", "w", force_zip64=True) as out:
                np.lib.format.write_array(out, np.ascontiguousarray(array), allow_pickle=False)


def write_frames(session_dir: str | os.PathLike, frames: np.ndarray, t_mono: np.ndarray,
                 name: str | None = None, seal: tuple[str, str] | None = None,
                 crop: int = 0, centre: tuple[int, int] | None = None, compress: bool = False) -> dict:
    """Write frames durably beside the session's log; returns the reference for the record.

    Parameters
    ----------
    session_dir : path
        The session's folder (``logs/<session_id>``).
    frames : ndarray (n, h, w, 3) uint8, or what ``prepare`` made of them
    t_mono : ndarray (n,)
        The camera's timestamps of the frames.
    name : str, optional
        File name without ``.npz`` (default: a fresh unique name).
    seal : (secret, label), optional
        Encrypt the file with a trial's secret (``label`` names the attempt, e.g.
        ``frames|<trial>|<n>``): an attempt's frames while its trial is sealed.
    crop : int
        Keep only the ``crop`` x ``crop`` square around ``centre`` (``centre_square``; the
        reference says ``"crop": {"side", "of", "origin"}``); 0 keeps the whole frame.
    centre : (u, v), optional
        The sensor's pixel in the camera's frame (default: the frame's centre).
    compress : bool
        Deflate the npz (level 1).
    """
    frames = np.asarray(frames)
    t_mono = np.asarray(t_mono, dtype=np.float64)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3:
        raise FramesError(f"frames must be (n, h, w, 3) uint8, got {frames.shape} {frames.dtype}")
    if t_mono.shape != (frames.shape[0],):
        raise FramesError(f"t_mono has shape {t_mono.shape}, frames {frames.shape[0]}")
    if not 0 < frames.shape[0] <= MAX_FRAMES:
        raise FramesError(f"{frames.shape[0]} frames: a reference holds 1..{MAX_FRAMES}")
    if crop and not MIN_CROP <= crop:
        raise FramesError(f"frames crop {crop} px: must be 0 (the whole frame) or >= {MIN_CROP}")
    whole = [int(s) for s in frames.shape[1:3]]
    if crop:
        left, top, _ = _square(whole[0], whole[1], crop, centre)
        frames = np.ascontiguousarray(centre_square(frames, crop, centre))
    name = name or f"f-{uuid.uuid4().hex[:16]}"
    if not _NAME.match(name):
        raise FramesError(f"frames file name {name!r} must be letters, digits, '.', '_' or '-'")
    folder = Path(session_dir) / FRAMES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / f"{name}.npz"
    if final.exists():
        raise FramesError(f"{final} exists already; frames files are never overwritten")
    tmp = folder / f".{name}.npz.tmp"
    try:
        with open(tmp, "wb") as f:
            if seal is None:
                _savez(f, frames, t_mono, compress)
            else:
                from analysis.allocation import seal_bytes

                plain = io.BytesIO()
                _savez(plain, frames, t_mono, compress)
                f.write(SEALED_MAGIC + seal_bytes(seal[0], seal[1], plain.getvalue()))
            f.flush()
            os.fsync(f.fileno())
        digest = _sha256(tmp)
        os.replace(tmp, final)
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise FramesError(f"cannot write frames to {final}: {exc.strerror or exc}") from None
    ref = {"file": f"{FRAMES_DIR}/{final.name}", "n": int(frames.shape[0]),
           "shape": [int(s) for s in frames.shape[1:]], "sha256": digest}
    if crop:
        ref["crop"] = {"side": int(frames.shape[1]), "of": whole, "origin": [left, top]}
    if seal is not None:
        ref.update(sealed=True, label=seal[1])
    return ref


def _resolve(session_dir: Path, ref) -> Path:
    if not isinstance(ref, dict) or not isinstance(ref.get("file"), str):
        raise FramesError(f"{session_dir}: frames reference {ref!r} has no 'file'")
    rel = Path(ref["file"])
    if rel.is_absolute() or ".." in rel.parts or len(rel.parts) != 2 or rel.parts[0] != FRAMES_DIR:
        raise FramesError(f"{session_dir}: frames reference {ref['file']!r} is not frames/<name>.npz")
    return session_dir / rel


def read_frames(session_dir: str | os.PathLike, ref: dict, verify: bool = True,
                secret: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The frames a record refers to: ``(frames (n, h, w, 3) uint8, t_mono (n,))``.

    A sealed file (an attempt's) needs its trial's ``secret`` (revealed by the
    experiment's end). Raises :class:`FramesError` naming the file when it is
    missing, sealed without the secret, its checksum (``verify``) or its arrays
    do not match the reference.
    """
    session_dir = Path(session_dir)
    path = _resolve(session_dir, ref)
    if not path.is_file():
        raise FramesError(f"{path}: frames file missing")
    if verify and ref.get("sha256") and _sha256(path) != ref["sha256"]:
        raise FramesError(f"{path}: checksum differs from the log's (file changed or damaged)")
    try:
        source = path
        if ref.get("sealed") or _is_sealed(path):
            source = io.BytesIO(_unsealed(path, ref, secret))
        with np.load(source, allow_pickle=False) as z:
            frames, t_mono = z["frame"], z["t_mono"]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise FramesError(f"{path}: not a frames file ({exc.__class__.__name__}: {exc})") from None
    n, shape = ref.get("n"), ref.get("shape")
    if (frames.dtype != np.uint8 or frames.ndim != 4 or (n is not None and frames.shape[0] != n)
            or (shape is not None and list(frames.shape[1:]) != list(shape)) or t_mono.shape != frames.shape[:1]):
        raise FramesError(f"{path}: holds {frames.shape} {frames.dtype}, the log says n={n} shape={shape}")
    return frames, t_mono


def _is_sealed(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(SEALED_MAGIC)) == SEALED_MAGIC


def _unsealed(path: Path, ref: dict, secret: str | None) -> bytes:
    from analysis.allocation import SealError, unseal_bytes

    if secret is None:
        raise FramesError(f"{path}: sealed until its experiment ends (the trial's secret opens it)")
    data = path.read_bytes()
    if not data.startswith(SEALED_MAGIC):
        raise FramesError(f"{path}: not a sealed frames file")
    try:
        return unseal_bytes(secret, str(ref.get("label", "")), data[len(SEALED_MAGIC):])
    except SealError as exc:
        raise FramesError(f"{path}: {exc}") from None


def orphans(session_dir: str | os.PathLike, records) -> list[Path]:
    """Frames files in the session no record refers to (left by a crash before the record)."""
    session_dir = Path(session_dir)
    used = {str(r["frames"]["file"]) for r in records
            if isinstance(r, dict) and isinstance(r.get("frames"), dict) and "file" in r["frames"]}
    folder = session_dir / FRAMES_DIR
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.npz") if f"{FRAMES_DIR}/{p.name}" not in used)


# ---------------------------------------------------------------- training sets

@dataclass
class FrameSet:
    """Labelled frames of the logs' episodes, for the image classifier.

    Attributes
    ----------
    frames : ndarray (n, h, w, 3) uint8, or what ``prepare`` made of them
    labels : ndarray (n,) int64
        The episode's effective label (layers pinched), per frame.
    groups : ndarray (n,) int64
        Index of the frame's episode in ``episode_keys`` (splits go by episode).
    episode_keys, episode_cloths : list of str
    episode_labels : ndarray (n_episodes,)
    problems : list of str
        Episodes left out, and why (a frames file missing or damaged).
    """

    frames: np.ndarray
    labels: np.ndarray
    groups: np.ndarray
    episode_keys: list[str]
    episode_cloths: list[str]
    episode_labels: np.ndarray
    problems: list[str] = field(default_factory=list)

    @property
    def n_episodes(self) -> int:
        return len(self.episode_keys)

    def summary(self) -> dict:
        per = {int(c): int((self.episode_labels == c).sum()) for c in np.unique(self.episode_labels)}
        return {"episodes": self.n_episodes, "frames": int(len(self.labels)), "episodes_per_class": per,
                "cloths": sorted(set(self.episode_cloths)),
                "frame_shape": [int(s) for s in self.frames.shape[1:]]}


def load_frame_set(logs_dir: str | os.PathLike, cloth: str | None = None, every: int = 1,
                   prepare=None, square: tuple[int, tuple[int, int] | None] | None = None) -> FrameSet:
    """Every labelled, kept episode in ``logs_dir`` that has frames (``cloth``: only that cloth's).

    ``every`` keeps every n-th frame of an episode (neighbouring frames of a
    still grasp are nearly the same picture). ``square=(side, centre)`` cuts
    the image classifier's square around ``centre`` (camera-frame pixels; None:
    the frame's centre) out of each episode's stored frames
    (:func:`classifier_square`: translated into a stored crop's coordinates,
    :class:`CropError` when it is not inside). ``prepare(frames) -> array`` is
    then applied to each episode's frames as they are read (e.g. the image
    model's resize: ``analysis.image_model.load_frames``), so a large set never
    sits in memory at full size. Raises ``FramesError`` when no episode has frames.
    """
    from analysis.logs import read_logs

    logs_dir = Path(logs_dir)
    if not logs_dir.exists():
        raise FramesError(f"log folder {logs_dir} does not exist")
    logs = read_logs(logs_dir)
    parts, labels, groups, keys, cloths, ep_labels, problems = [], [], [], [], [], [], []
    shape = None
    for ep in logs.episodes():
        ref = ep.record.get("frames")
        if ref is None or ep.label is None or (cloth is not None and ep.cloth != cloth):
            continue
        session = logs.session(ep.session_id)
        try:
            frames, _ = read_frames(session.path, ref)
        except FramesError as exc:
            problems.append(f"episode {ep.key}: {exc}")
            continue
        if square is not None:
            frames = classifier_square(frames, ref, square[0], square[1],
                                       where=str(_resolve(Path(session.path), ref)))
        frames = frames[::max(1, int(every))]
        if prepare is not None:
            frames = np.asarray(prepare(frames))
        if shape is None:
            shape = frames.shape[1:]
        elif frames.shape[1:] != shape:
            problems.append(f"episode {ep.key}: frames {frames.shape[1:]} differ from the first episode's {shape}")
            continue
        g = len(keys)
        keys.append(ep.key)
        cloths.append(ep.cloth or "")
        ep_labels.append(int(ep.label))
        parts.append(frames)
        labels.append(np.full(len(frames), int(ep.label), np.int64))
        groups.append(np.full(len(frames), g, np.int64))
    if not parts:
        what = f" of cloth {cloth}" if cloth else ""
        raise FramesError(f"no labelled episodes{what} with camera frames in {logs_dir}"
                          + (f" ({len(problems)} left out; first: {problems[0]})" if problems else ""))
    return FrameSet(np.concatenate(parts), np.concatenate(labels), np.concatenate(groups), keys, cloths,
                    np.asarray(ep_labels, np.int64), problems)
