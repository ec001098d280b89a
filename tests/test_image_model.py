"""The image classifier: ResNet-18's size, its preprocessing, training, its file, its window decision.

Everything runs on the CPU in the small configuration (64 px input) on a few
simulated episodes, so the module takes seconds, not the paper's hours.
"""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import torch  # noqa: E402  (the image path is tested, never skipped: the test extra installs torch)

from analysis.frames import FramesError, load_frame_set, orphans, read_frames, write_frames  # noqa: E402
from analysis.image_model import (N_PARAMETERS, SMALL, ImageModelError,  # noqa: E402
                                  load_image_model, load_pretrained, network_input, prepare_frames,
                                  resnet18_4, train_image_model)
from tests.helpers import REPO  # noqa: E402

TINY = replace(SMALL, epochs=6, batch=8, val_fraction=0.0, threads=2)


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    """Two simulated episodes per intended label, 3 frames each, 160 x 120 frames."""
    from station.sim_episodes import record_episodes

    logs = tmp_path_factory.mktemp("sim-images")
    record_episodes(logs, "gray_towel", per_label=2, seed=4, frames_per_episode=3, width=160, height=120)
    return logs


@pytest.fixture(scope="module")
def trained(sim_logs):
    fs = load_frame_set(sim_logs, prepare=lambda f: prepare_frames(f, TINY))
    model, report = train_image_model(fs, TINY)
    return fs, model, report


def test_resnet18_with_a_four_class_head_has_the_papers_parameter_count():
    net = resnet18_4()
    assert sum(p.numel() for p in net.parameters() if p.requires_grad) == N_PARAMETERS == 11_178_564
    assert net.fc.out_features == 4


def test_a_forward_and_backward_pass_gives_four_logits_and_gradients():
    net = resnet18_4()
    x = torch.randn(2, 3, 64, 64)
    logits = net(x)
    assert logits.shape == (2, 4)
    torch.nn.functional.cross_entropy(logits, torch.tensor([0, 3])).backward()
    assert net.conv1.weight.grad is not None and net.conv1.weight.grad.abs().sum() > 0
    assert net.fc.weight.grad.abs().sum() > 0


def test_preprocessing_crops_around_the_sensor_resizes_and_crops_or_flips():
    frames = np.zeros((3, 480, 640, 3), np.uint8)
    frames[:, 240, 320] = 255                       # the frame's centre: where the sensor is
    frames[:, 60:420, 140:150] = 100                # the crop's left edge (u 140..499), not its right
    cfg = replace(SMALL, crop=360, resize=72, size=64)
    p = prepare_frames(frames, cfg)
    assert p.shape == (3, 3, 72, 72) and p.dtype == np.uint8
    assert p[0, :, :, :3].mean() > 60 and p[0, :, :, -3:].mean() < 1   # left band in, right side empty
    test = network_input(p, cfg, "cpu", train=False)
    assert test.shape == (3, 3, 64, 64) and torch.equal(test[0], network_input(p, cfg, "cpu")[0])
    gen = torch.Generator().manual_seed(0)
    train = network_input(np.repeat(p[:1], 16, 0), cfg, "cpu", train=True, generator=gen)
    assert train.shape == (16, 3, 64, 64)
    left_heavy = (train[:, :, :, :8].mean(dim=(1, 2, 3)) > train[:, :, :, -8:].mean(dim=(1, 2, 3)))
    assert 0 < int(left_heavy.sum()) < 16           # some flipped, some not
    small = prepare_frames(np.zeros((1, 120, 160, 3), np.uint8), cfg)   # frame smaller than the crop
    assert small.shape == (1, 3, 72, 72)


def test_training_on_a_tiny_simulated_set_lowers_the_loss(trained):
    fs, model, report = trained
    assert fs.n_episodes == 8 and len(fs.labels) == 24
    losses = [row["train_loss"] for row in report.history]
    assert len(losses) == TINY.epochs and losses[-1] < 0.7 * losses[0]


def test_the_model_file_round_trips_and_loads_no_code(trained, sim_logs, tmp_path):
    fs, model, _ = trained
    path = model.save(tmp_path / "image.safetensors")
    assert path.read_bytes()[:8] and b"singulate-image-model/1" in path.read_bytes()[:20000]
    back = load_image_model(path)
    frames, _ = read_frames(next(p for p in sim_logs.iterdir() if p.is_dir()),
                            next(iter(_episode_refs(sim_logs))))
    assert np.array_equal(back.predict(frames), model.predict(frames))
    assert back.config.preprocessing() == model.config.preprocessing()
    assert back.metadata["training"]["episodes"] == 8 and back.n_parameters == N_PARAMETERS
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{not json")
    with pytest.raises(ImageModelError, match="bad.safetensors"):
        load_image_model(bad)
    from safetensors.torch import save_file
    save_file({"w": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(ImageModelError, match="without singulate metadata"):
        load_image_model(tmp_path / "other.safetensors")


def _episode_refs(logs):
    from analysis.logs import read_logs
    return [ep.record["frames"] for ep in read_logs(logs).episodes()]


def test_decide_is_the_mode_and_the_window_decider_agrees(trained, sim_logs):
    fs, model, _ = trained
    session = next(p for p in sim_logs.iterdir() if p.is_dir())
    frames = np.concatenate([read_frames(session, r)[0] for r in _episode_refs(sim_logs)[:3]])
    whole = model.decide(frames)
    assert sum(whole.counts) == len(frames) and whole.counts[whole.mode] == max(whole.counts)
    w = model.window(max_batch=2)
    for i in range(0, len(frames), 2):
        w.add(frames[i:i + 2])
    d = w.decide(timeout=60)
    assert d.mode == whole.mode and d.counts == whole.counts
    behind = model.window(max_batch=1)
    behind.add(frames)                       # all at once: more than it classifies before decide()
    assert behind.decide(timeout=60).counts == whole.counts    # every frame counts, none dropped
    # only the window's frames count: those added before t0 or at/after t1 do not
    t = np.arange(len(frames)) * 0.02
    timed = model.window(max_batch=3)
    timed.add(frames, t)
    inside = timed.decide(t0=t[2], t1=t[-2])
    assert sum(inside.counts) == len(frames) - 4
    assert inside.counts == model.decide(frames[2:-2]).counts
    with pytest.raises(ValueError, match="no frames"):
        model.window().decide(timeout=5)
    with pytest.raises(ValueError, match="times"):
        model.window().add(frames[:2], [0.0])


def test_pretrained_weights_come_from_a_local_torchvision_file(tmp_path):
    from torchvision.models import resnet18

    imagenet_like = resnet18(weights=None)              # 1000 classes, torchvision's layout
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(imagenet_like.state_dict(), path)
    net = resnet18_4()
    got = load_pretrained(net, path)
    assert got["layers"] == len([k for k in imagenet_like.state_dict() if not k.startswith("fc.")])
    assert torch.equal(net.conv1.weight, imagenet_like.conv1.weight) and net.fc.out_features == 4
    with pytest.raises(ImageModelError, match="no such file.*nothing is downloaded"):
        load_pretrained(resnet18_4(), tmp_path / "missing.pth")
    torch.save({"conv9.weight": torch.zeros(1)}, tmp_path / "junk.pth")
    with pytest.raises(ImageModelError, match="not ResNet-18 weights"):
        load_pretrained(resnet18_4(), tmp_path / "junk.pth")


def test_frames_files_round_trip_and_damage_is_named(tmp_path):
    frames = np.random.default_rng(0).integers(0, 256, (4, 12, 16, 3), dtype=np.uint8)
    ref = write_frames(tmp_path, frames, np.arange(4) * 0.02)
    assert ref["file"].startswith("frames/") and ref["n"] == 4 and ref["shape"] == [12, 16, 3]
    got, t = read_frames(tmp_path, ref)
    assert np.array_equal(got, frames) and np.allclose(t, np.arange(4) * 0.02)
    assert orphans(tmp_path, [{"type": "episode", "frames": ref}]) == []
    assert len(orphans(tmp_path, [])) == 1               # written, its record never was (a crash)
    path = tmp_path / ref["file"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(FramesError, match="checksum"):
        read_frames(tmp_path, ref)
    path.unlink()
    with pytest.raises(FramesError, match="missing"):
        read_frames(tmp_path, ref)
    with pytest.raises(FramesError, match="not frames/<name>.npz"):
        read_frames(tmp_path, {**ref, "file": "../../etc/passwd"})
    with pytest.raises(FramesError, match=r"\(n, h, w, 3\) uint8"):
        write_frames(tmp_path, frames.astype(np.float32), np.arange(4))


def test_a_damaged_episode_is_left_out_and_named(sim_logs, tmp_path):
    import shutil

    logs = tmp_path / "logs"
    shutil.copytree(sim_logs, logs)
    session = next(p for p in logs.iterdir() if p.is_dir())
    first = _episode_refs(logs)[0]
    (session / first["file"]).unlink()
    fs = load_frame_set(logs, prepare=lambda f: prepare_frames(f, TINY))
    assert fs.n_episodes == 7 and len(fs.problems) == 1 and "missing" in fs.problems[0]


def singulate(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "station.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_train_image_and_eval_image_from_the_command_line(sim_logs, tmp_path):
    out = tmp_path / "m.safetensors"
    r = singulate("analysis", "train-image", "--logs", str(sim_logs), "--small", "--epochs", "1",
                  "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["n_parameters"] == N_PARAMETERS and report["training"]["epochs"] == 1
    assert report["training"]["pretrained"] is None and out.is_file() and "from scratch" in r.stderr
    ev = singulate("analysis", "eval-image", "--model", str(out), "--logs", str(sim_logs), "--json")
    assert ev.returncode == 0, ev.stderr
    res = json.loads(ev.stdout)
    assert res["classes"] == [0, 1, 2, 3] and len(res["confusion"]) == 4
    assert res["episodes"] == len(report["training"]["val_episodes"])   # the training episodes left out
    fig = tmp_path / "confusion.txt"
    pl = singulate("analysis", "plot", "confusion", "--model", str(out), "--save", str(fig))
    assert pl.returncode == 0, pl.stderr
    assert fig.is_file() and "validation confusion" in fig.read_text()
    none = singulate("analysis", "train-image", "--logs", str(tmp_path / "empty"), "--small")
    assert none.returncode == 1 and none.stderr.count("\n") == 1 and "does not exist" in none.stderr


def test_the_log_refuses_an_episode_whose_frames_reference_is_malformed(tmp_path):
    from analysis.logs import SessionLog

    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="test")
    ref = write_frames(log.path, np.zeros((1, 4, 4, 3), np.uint8), np.zeros(1))
    log.append({"type": "episode", "cloth": "gray_towel", "label": 1, "frames": ref})
    for bad in ({"file": "/etc/passwd", "n": 1, "shape": [4, 4, 3], "sha256": "x"}, {**ref, "n": 0}, "frames/x.npz",
                {**ref, "crop": {"side": 4, "of": [8, 8], "origin": [-1, 2]}}, {**ref, "crop": {"side": 4}}):
        with pytest.raises(ValueError, match="frames"):
            log.append({"type": "episode", "cloth": "gray_towel", "label": 1, "frames": bad})
    log.close()


# ---------------------------------------------------------------- bf16, checked against float32

def test_a_trained_model_file_carries_check_frames_with_their_float32_classes(trained, tmp_path):
    fs, model, _ = trained
    path = model.save(tmp_path / "checked.safetensors")
    back = load_image_model(path)                     # float32 unless asked
    assert back.precision == "float32"
    frames, logits = back.check
    assert frames.dtype == np.uint8 and frames.shape[1:] == (3, TINY.resize, TINY.resize)
    assert 8 <= len(frames) <= 32 and logits.shape == (len(frames), 4)
    # the stored classes are the float32 model's on those frames
    assert np.array_equal(back.predict_prepared(frames), logits.argmax(1))
    assert back.metadata["check"]["n"] == len(frames)


def test_bf16_is_used_when_its_classes_agree_with_float32_on_the_check_frames(trained, tmp_path):
    fs, model, _ = trained
    path = model.save(tmp_path / "checked.safetensors")
    fast = load_image_model(path, precision="bf16")
    assert fast.precision == "bf16"
    assert "bf16" in fast.precision_note and "agree with float32" in fast.precision_note
    exact = load_image_model(path)
    frames, _ = exact.check
    same = np.mean(fast.predict_prepared(frames) == exact.predict_prepared(frames))
    assert same >= 1 - 1 / 32
    auto = load_image_model(path, precision="auto")   # this CPU computes bfloat16 natively (AMX)
    assert auto.precision == ("bf16" if torch.cpu._is_avx512_bf16_supported() else "float32")
    with pytest.raises(ValueError, match="precision"):
        load_image_model(path, precision="fp8")


def test_bf16_is_refused_in_one_line_when_it_disagrees_or_cannot_be_checked(trained, tmp_path):
    from safetensors.torch import load_file, save_file
    from safetensors import safe_open

    fs, model, _ = trained
    path = model.save(tmp_path / "checked.safetensors")
    tensors = load_file(str(path))
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
    # the recorded float32 logits say another class for every frame: bf16 cannot match them
    logits = tensors["check.logits"]
    tensors["check.logits"] = logits.roll(1, dims=1)
    save_file(tensors, str(tmp_path / "differs.safetensors"), metadata=meta)
    refused = load_image_model(tmp_path / "differs.safetensors", precision="bf16")
    assert refused.precision == "float32"
    note = refused.precision_note
    assert "\n" not in note and "bf16 refused" in note and "differs.safetensors" in note
    assert f"of {len(logits)} check frames" in note and "at most" in note
    # a file from before the check (no check frames): bf16 refused, float32 used
    old = {k: v for k, v in tensors.items() if not k.startswith("check.")}
    save_file(old, str(tmp_path / "old.safetensors"), metadata=meta)
    back = load_image_model(tmp_path / "old.safetensors", precision="bf16")
    assert back.precision == "float32" and back.check is None
    assert "no check frames" in back.precision_note and "\n" not in back.precision_note


def test_training_ends_with_batch_norm_statistics_of_the_final_weights(trained):
    """A short run from scratch left the norms' moving averages lagging the final weights: a
    bootstrap model then said 3 layers for every validation frame (0.28) though it had learnt
    (0.97 with recomputed statistics). The saved model's statistics are its final weights' own."""
    import copy

    from analysis.image_model import ImageModel, recalibrate_batch_norm

    fs, model, _ = trained
    assert model.metadata["training"]["batch_norm"] == "recalibrated"
    again = ImageModel(copy.deepcopy(model.net), model.config)
    recalibrate_batch_norm(again, fs.frames)             # TINY validates on nothing: all train
    norms = [(a, b) for a, b in zip(model.net.modules(), again.net.modules())
             if isinstance(a, torch.nn.BatchNorm2d)]
    assert len(norms) == 20
    for a, b in norms:
        assert torch.allclose(a.running_mean, b.running_mean, atol=1e-5)
        assert torch.allclose(a.running_var, b.running_var, rtol=1e-4, atol=1e-5)
    # statistics far off make the model say one class; recomputing them gives its classes back
    exact = model.predict_prepared(fs.frames)
    for m in again.net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_var.mul_(1e4)
    recalibrate_batch_norm(again, fs.frames)
    assert np.array_equal(again.predict_prepared(fs.frames), exact)
    assert again.net.layer1[0].bn1.momentum == 0.1 and not again.net.training


def test_bf16s_check_forgives_one_near_tie_in_a_small_check_set_but_not_two(trained):
    """Fewer than 32 check frames: one frame may change class (1 in 32 rounded up), never more than
    a quarter of them (a check of 3 frames forgives none)."""
    _, model, _ = trained
    frames = model.check[0][:8]
    assert len(frames) == 8
    fast_classes = model._predict_logits(_bf16(model), frames).argmax(1)

    def recorded(changed: int) -> np.ndarray:      # float32 logits whose classes differ from bf16's on `changed`
        classes = fast_classes.copy()
        classes[:changed] = (classes[:changed] + 1) % 4
        return np.eye(4, dtype=np.float32)[classes] * 5.0
    kept = model.check                              # the module's model: put back as it was
    try:
        for n, changed, used, said in ((8, 1, "bf16", "7 of 8 check frames agree"),
                                       (8, 2, "float32", "2 of 8 check frames of the model, at most 1 allowed"),
                                       (3, 1, "float32", "at most 0 allowed"), (8, 0, "bf16", "8 of 8")):
            model.check = (frames[:n], recorded(changed)[:n])
            note = model.use_precision("bf16")
            assert model.precision == used and said in note, note
    finally:
        model.check = kept
        model.use_precision("float32")
    from analysis.image_model import check_allowed

    assert [check_allowed(n) for n in (1, 3, 4, 8, 32, 33, 64)] == [0, 0, 1, 1, 1, 2, 2]


def _bf16(model):
    from analysis.image_model import _bf16_network
    return _bf16_network(model.net)


# ---------------------------------------------------------------- recorded frames' size

def _camera_frames(n=3, h=480, w=640):
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    frames[:, h // 2 - 30:h // 2 + 30, w // 2 - 30:w // 2 + 30] = 200   # the sensor, in the centre
    return frames


def test_frames_can_be_stored_as_the_classifiers_crop_and_it_sees_the_same_picture(tmp_path):
    from analysis.image_model import PAPER

    frames = _camera_frames()
    ref = write_frames(tmp_path, frames, np.arange(3) * 0.02, crop=360)
    assert ref["shape"] == [360, 360, 3] and ref["crop"] == {"side": 360, "of": [480, 640], "origin": [140, 60]}
    got, _ = read_frames(tmp_path, ref)                   # readers need nothing new
    assert got.shape == (3, 360, 360, 3)
    assert np.array_equal(got, frames[:, 60:420, 140:500])   # the square around the frame's centre
    for cfg in (PAPER, SMALL):                           # the classifier's input is the same
        assert np.array_equal(prepare_frames(got, cfg), prepare_frames(frames, cfg))
    small = write_frames(tmp_path, _camera_frames(2, 120, 160), np.arange(2.0), crop=360)
    assert small["shape"] == [120, 120, 3]                # a frame smaller than the crop: its shorter side
    whole = write_frames(tmp_path, frames, np.arange(3.0), crop=0)
    assert whole["shape"] == [480, 640, 3] and "crop" not in whole
    assert (tmp_path / ref["file"]).stat().st_size < 0.45 * (tmp_path / whole["file"]).stat().st_size
    with pytest.raises(FramesError, match="crop"):
        write_frames(tmp_path, frames, np.arange(3.0), crop=8)


def test_frames_can_be_stored_compressed_sealed_or_not_and_read_as_before(tmp_path):
    frames = np.zeros((4, 120, 160, 3), np.uint8)
    frames[:, :, :80] = 90                               # a picture that deflates well
    plain = write_frames(tmp_path, frames, np.arange(4.0))
    packed = write_frames(tmp_path, frames, np.arange(4.0), compress=True)
    assert (tmp_path / packed["file"]).stat().st_size < 0.2 * (tmp_path / plain["file"]).stat().st_size
    assert np.array_equal(read_frames(tmp_path, packed)[0], frames)
    sealed = write_frames(tmp_path, frames, np.arange(4.0), compress=True, crop=100,
                          seal=("ab" * 16, "frames|t1|1"))
    with pytest.raises(FramesError, match="sealed"):
        read_frames(tmp_path, sealed)
    got, t = read_frames(tmp_path, sealed, secret="ab" * 16)
    assert got.shape == (4, 100, 100, 3) and np.array_equal(got, frames[:, 10:110, 30:130])


# ---------------------------------------------------------------- a sensor off the frame's centre

def _off_centre_session(tmp_path, frames, **write):
    """A session of one labelled episode whose frames are stored as ``write`` says."""
    from analysis.logs import SessionLog

    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="test")
    ref = write_frames(log.path, frames, np.arange(len(frames)) * 0.02, **write)
    log.append({"type": "episode", "cloth": "gray_towel", "label": 1, "frames": ref})
    log.close()
    return log.path, ref


def test_training_reads_the_classifiers_square_around_an_off_centre_sensor_whatever_was_stored(tmp_path):
    """The lead's case: a sensor at (100, 100) of a 640 x 480 frame. Training and evaluation must
    see the pixels the live classifier crops from the whole frame (``prepare_frames``)."""
    from analysis.frames import CropError
    from analysis.image_model import load_frames

    frames = np.random.default_rng(2).integers(0, 256, (3, 480, 640, 3), dtype=np.uint8)
    cfg = replace(SMALL, crop=160, centre=(100, 100))
    live = prepare_frames(frames, cfg)                    # what the station's classifier sees
    whole, _ = _off_centre_session(tmp_path / "whole", frames)
    around, ref = _off_centre_session(tmp_path / "around", frames, crop=200, centre=(100, 100))
    assert ref["crop"] == {"side": 200, "of": [480, 640], "origin": [0, 0]}   # moved inside the frame
    near, ref = _off_centre_session(tmp_path / "near", frames, crop=240, centre=(300, 200))
    assert ref["crop"]["origin"] == [180, 80]
    for logs in (whole, around):
        assert np.array_equal(load_frames(logs.parent, cfg).frames, live)
    # the centred crop (the station's default) does not hold the square around (100, 100): refused
    # in one line naming the file and the centre, never trained on the wrong region
    centred, ref = _off_centre_session(tmp_path / "centred", frames, crop=360)
    for logs in (centred, near):
        with pytest.raises(CropError) as err:
            load_frames(logs.parent, cfg)
        line = str(err.value)
        assert "\n" not in line and "centre (100, 100)" in line and ".npz" in line
        assert "record_crop = 0" in line
    # a square that is inside a stored crop is cut from it at the right place
    inside = replace(cfg, centre=(330, 220))
    assert np.array_equal(load_frames(near.parent, inside).frames, prepare_frames(frames, inside))


def test_a_crop_stored_before_its_origin_was_recorded_reads_as_centred(tmp_path):
    """Old references ``"crop": {"side", "of"}`` (no origin) were the square around the frame's centre."""
    from analysis.image_model import load_frames
    from analysis.logs import SessionLog

    frames = np.random.default_rng(3).integers(0, 256, (2, 480, 640, 3), dtype=np.uint8)
    log = SessionLog.create(tmp_path, cloth="gray_towel", operator="test")
    ref = write_frames(log.path, frames, np.arange(2.0), crop=360)
    del ref["crop"]["origin"]
    log.append({"type": "episode", "cloth": "gray_towel", "label": 2, "frames": ref})
    log.close()
    for cfg in (SMALL, replace(SMALL, crop=200, centre=(300, 250))):
        assert np.array_equal(load_frames(tmp_path, cfg).frames, prepare_frames(frames, cfg))
