"""fxh-data preview: the MP4 read back with PyAV (FFmpeg's libraries), the sheet with Pillow."""

import json
import struct

import av
import numpy as np
import pytest
from PIL import Image

from fxh_cli.data import main
from fxh_data.assets import biwi_region, biwi_topology
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.exports.preview import LABEL_H, make_panels, write_preview


def _decode(path: str) -> tuple[list[np.ndarray], dict]:
    with av.open(path) as c:
        info = {"video": c.streams.video[0].codec_context.name,
                "audio": [s.codec_context.name for s in c.streams.audio],
                "rate": float(c.streams.video[0].average_rate), "seconds": c.duration / 1e6}
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    with av.open(path) as c:
        if c.streams.audio:
            samples = [f.to_ndarray() for f in c.decode(audio=0)]
            info["audio_seconds"] = sum(s.shape[-1] for s in samples) / c.streams.audio[0].codec_context.sample_rate
    return frames, info


def top_level_boxes(path: str) -> list[str]:
    """The MP4's top-level box types in file order (ISO/IEC 14496-12: 32-bit size, type; size 1:
    a 64-bit size follows; size 0: to the end of the file)."""
    data = open(path, "rb").read()
    types, at = [], 0
    while at < len(data):
        size, kind = struct.unpack(">I4s", data[at:at + 8])
        if size == 1:
            size = struct.unpack(">Q", data[at + 8:at + 16])[0]
        elif size == 0:
            size = len(data) - at
        assert size >= 8, f"bad box size {size} at byte {at}"
        types.append(kind.decode("latin-1"))
        at += size
    assert at == len(data)
    return types


def test_video_has_every_frame_the_audio_and_three_panels(prepared, tmp_path, capsys):
    ds = PreparedDataset(prepared)
    key = max(ds.keys(), key=lambda k: ds[k].vertices.shape[0])
    s = ds[key]
    gt = ds.to_raw(s.subject, np.asarray(s.vertices), s.framestats)
    pred = gt + np.float32(1.5) * np.sin(np.arange(gt.shape[1]) / 50.0)[None, :, None].astype(np.float32)
    np.save(tmp_path / "pred.npy", pred)
    out = tmp_path / "cmp.mp4"
    assert main(["preview", prepared, "--key", key, "--npy", str(tmp_path / "pred.npy"), "-o", str(out),
                 "--size", "192", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    t = len(gt)
    frames, info = _decode(str(out))
    assert len(frames) == t == r["frames"] and info["rate"] == 25
    assert info["video"] == "h264" and info["audio"] == ["aac"]
    assert abs(info["audio_seconds"] - t / 25) < 0.05  # AAC codes in 1024-sample blocks
    assert abs(info["seconds"] - t / 25) < 0.05
    assert frames[0].shape == (192 + LABEL_H, 3 * 192, 3)
    boxes = top_level_boxes(str(out))  # the index before the media: a browser plays it while loading
    assert boxes[0] == "ftyp" and boxes.index("moov") < boxes.index("mdat")
    assert r["panels"] == ["ground truth", "prediction", "error, mm"]
    assert r["error_max"] == pytest.approx(1.5 * np.sqrt(3), rel=1e-3)  # the same offset on x, y and z
    # the error panel is in colour, the others in grey
    face = frames[0][LABEL_H:]
    chroma = face.astype(int).max(-1) - face.astype(int).min(-1)
    assert (chroma[:, 2 * 192:] > 40).mean() > 0.05 and (chroma[:, :2 * 192] > 40).mean() < 0.01
    sheet = Image.open(tmp_path / "cmp.png")
    assert sheet.width == 2 * (3 * 192 // 2) and sheet.height == 4 * ((192 + LABEL_H) // 2 + LABEL_H)


def test_frames_show_the_face_and_an_open_mouth_differs_from_a_closed_one(tmp_path):
    verts, faces = biwi_topology()
    lips = biwi_region("lve")
    lower = lips[verts[lips, 1] < np.median(verts[lips, 1])]
    opened = verts.copy()
    opened[lower, 1] -= 0.05  # the lower half of the lip region drops by 5 % of the face height
    seq = np.stack([verts, opened, opened, verts]).astype(np.float32)
    out = str(tmp_path / "mouth.mp4")
    r = write_preview(out, make_panels(seq, None), faces, verts, 25, None, size=256, progress=False)
    frames, info = _decode(out)
    assert len(frames) == 4 and info["audio"] == [] and r["audio"] is False
    boxes = top_level_boxes(out)
    assert boxes.index("moov") < boxes.index("mdat")
    img = [f[LABEL_H:].astype(int) for f in frames]
    for f in img:
        assert (f.min(-1) < 235).mean() > 0.2  # the face covers a good part of the panel
    closed_vs_closed = np.abs(img[0] - img[3]).max(-1)
    open_vs_closed = np.abs(img[0] - img[1]).max(-1)
    assert (open_vs_closed > 40).sum() > 50 * max(1, (closed_vs_closed > 40).sum())
    ys, _ = np.nonzero(open_vs_closed > 40)
    face_rows = np.nonzero((img[0].min(-1) < 235).any(1))[0]
    assert ys.mean() > (face_rows.min() + face_rows.max()) / 2  # the change is in the lower face


def test_preview_errors_are_one_line(prepared, tmp_path, capsys):
    assert main(["preview", prepared, "-o", str(tmp_path / "x.mp4")]) == 2
    assert "give --key" in capsys.readouterr().err
    assert main(["preview", prepared, "--key", "F1_01", "--size", "100", "-o", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "multiple of 16" in err and not (tmp_path / "x.mp4").exists()


def test_a_prediction_alone_with_its_recording(prepared, tmp_path, capsys):
    from kit import noise_audio, wav_bytes

    ds = PreparedDataset(prepared)
    pred = np.repeat(ds.template("F1", raw=True)[None], 5, 0).astype(np.float32)
    np.save(tmp_path / "p.npy", pred)
    (tmp_path / "a.wav").write_bytes(wav_bytes(noise_audio(0.2, 44100), 44100))  # 5 frames at 25 fps
    assert main(["preview", prepared, "--npy", str(tmp_path / "p.npy"), "--subject", "F1", "--audio",
                 str(tmp_path / "a.wav"), "-o", str(tmp_path / "p"), "--size", "128", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["panels"] == ["prediction"] and r["video"].endswith("p.mp4") and r["audio"]
    frames, info = _decode(r["video"])
    assert len(frames) == 5 and info["audio"] == ["aac"] and frames[0].shape == (128 + LABEL_H, 128, 3)
