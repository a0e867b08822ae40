"""Live Link Face's CSV take and UDP stream (fxh_data.exports.livelink): each read back by a reader
of its own (the csv module; the pylivelinkface package and the documented packet layout, parsed
here with struct) and compared with the weights written, frame by frame."""

from __future__ import annotations

import csv
import json
import os
import re
import socket
import struct
import threading
import time

import numpy as np
import pytest
import soundfile as sf
from kit import TEMPLATE, cli, one_line
from pylivelinkface import FaceBlendShape, PyLiveLinkFace

from fxh_data.errors import InputError, UsageError
from fxh_data.exports.livelink import (
    LIVE_LINK_COLUMNS,
    LiveLinkSender,
    device_id_of,
    live_link_columns,
    parse_address,
    timecode,
    write_live_link_csv,
)
from fxh_data.motion.channels import ARKIT52

# the header of a take Live Link Face recorded (DaVinkie/thesis-master, MySlate_1_Vislabs_iPhone.csv), verbatim
APP_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,EyeLookUpLeft,EyeSquintLeft,"
    "EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,EyeLookOutRight,EyeLookUpRight,EyeSquintRight,"
    "EyeWideRight,JawForward,JawRight,JawLeft,JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,MouthLeft,"
    "MouthSmileLeft,MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,"
    "MouthStretchLeft,MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,MouthShrugUpper,"
    "MouthPressLeft,MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,MouthUpperUpLeft,MouthUpperUpRight,"
    "BrowDownLeft,BrowDownRight,BrowInnerUp,BrowOuterUpLeft,BrowOuterUpRight,CheekPuff,CheekSquintLeft,"
    "CheekSquintRight,NoseSneerLeft,NoseSneerRight,TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,"
    "LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll"
)
T = 30


def apple_named(seed: int = 0, t: int = T) -> tuple[np.ndarray, list[str]]:
    """(t, 52) float32 weights in [0, 1] under Apple's spelling (``jawOpen``), columns shuffled."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(ARKIT52))
    names = [ARKIT52[i][0].lower() + ARKIT52[i][1:] for i in order]
    return rng.random((t, len(ARKIT52)), dtype=np.float32), names


def test_the_csv_is_the_apps_form_and_reads_back_to_the_numbers(tmp_path):
    weights, names = apple_named()
    path = str(tmp_path / "take.csv")
    assert write_live_link_csv(path, live_link_columns(weights, names, "w.npy"), 25) == T
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert ",".join(rows[0]) == APP_HEADER
    assert len(rows) == T + 1 and all(len(r) == 63 and r[1] == "61" for r in rows[1:])
    assert [rows[1 + t][0] for t in (0, 1, 24, 25, 29)] == [
        "00:00:00:00.000", "00:00:00:01.000", "00:00:00:24.000", "00:00:01:00.000", "00:00:01:04.000"]
    header = rows[0]
    for column, name in enumerate(names):
        cells = [r[header.index(name[0].upper() + name[1:])] for r in rows[1:]]
        # 10 decimals, as the app: each number is the weight rounded to 1e-10
        assert cells == [f"{float(w):.10f}" for w in weights[:, column]]
        assert np.abs(np.array(cells, float) - weights[:, column]).max() <= 5e-11
    for name in LIVE_LINK_COLUMNS[52:]:  # no head or eye rotation is known: zero
        assert {r[header.index(name)] for r in rows[1:]} == {"0.0000000000"}


def test_the_timecode_counts_frames_within_the_second_at_the_sequences_rate(tmp_path):
    path = str(tmp_path / "take.csv")
    write_live_link_csv(path, np.zeros((61, 61), np.float32), 60)
    with open(path, newline="") as f:
        stamps = [r[0] for r in list(csv.reader(f))[1:]]
    assert stamps[58:] == ["00:00:00:58.000", "00:00:00:59.000", "00:00:01:00.000"]
    assert timecode((3 * 3600 + 61) * 30 + 2, 30) == "03:01:01:02.000"
    # at 12.5 fps the second starts half-way through frame 12: frame 13 is half a frame into it
    assert [timecode(t, 12.5) for t in (12, 13, 25)] == ["00:00:00:12.000", "00:00:01:00.500", "00:00:02:00.000"]


def test_rotations_the_source_names_are_carried_and_any_other_channel_is_refused():
    weights, names = apple_named(t=4)
    head = np.arange(4, dtype=np.float32)[:, None] / 10
    cols = live_link_columns(np.hstack([weights, head]), [*names, "headYaw"], "w.npy")
    assert np.array_equal(cols[:, LIVE_LINK_COLUMNS.index("HeadYaw")], head[:, 0])
    assert not cols[:, 53:].any()
    with pytest.raises(InputError) as e:
        live_link_columns(weights[:, 1:], names[1:], "w.npy")
    missing = names[0][0].upper() + names[0][1:]
    assert str(e.value) == f"w.npy: channel {missing!r} of the arkit52 set is missing"
    with pytest.raises(InputError) as e:
        live_link_columns(np.hstack([weights, head]), [*names, "Smile"], "w.npy")
    assert str(e.value) == "w.npy: channel 'Smile' is not in the arkit52 set"
    with pytest.raises(InputError) as e:
        live_link_columns(np.hstack([weights, head, head]), [*names, "HeadYaw", "headyaw"], "w.npy")
    assert str(e.value) == "w.npy: channel 'headyaw' is given twice (columns 53 and 54)"
    weights[2, 5] = np.nan
    with pytest.raises(InputError) as e:
        live_link_columns(weights, names, "w.npy")
    assert str(e.value) == f"w.npy: frame 2: {names[5][0].upper() + names[5][1:]} is not a finite number"


def receiver() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # every packet of a fast send waits here
    s.bind(("127.0.0.1", 0))
    s.settimeout(10)
    return s


def documented(packet: bytes) -> dict:
    """The packet by the documented layout (fxh_data.exports.livelink's docstring), checked whole."""
    version, n = struct.unpack_from(">Bi", packet, 0)
    device = packet[5:5 + n].decode()
    (m,) = struct.unpack_from(">i", packet, 5 + n)
    at = 9 + n + m
    frame, sub, num, den, count = struct.unpack_from(">ifiiB", packet, at)
    assert len(packet) == at + 17 + 4 * count
    values = struct.unpack_from(f">{count}f", packet, at + 17)
    return {"version": version, "device": device, "subject": packet[9 + n:at].decode(), "frame": frame,
            "sub": sub, "rate": (num, den), "count": count, "values": values}


def test_every_frame_arrives_over_udp_as_pylivelinkface_and_the_layout_read_it():
    weights, names = apple_named(seed=3, t=40)
    cols = live_link_columns(weights, names, "w.npy")
    with receiver() as rx, LiveLinkSender("127.0.0.1", rx.getsockname()[1], "fxh_F2", 25, realtime=False) as tx:
        tx.send(cols[:7])
        tx.send(cols[7:])  # frame numbers go on from one call to the next
        packets = [rx.recv(2048) for _ in range(len(cols))]
        assert tx.result().frames == 40 and tx.result().address == "127.0.0.1"
    for t, packet in enumerate(packets):
        ok, face = PyLiveLinkFace.decode(packet)
        assert ok and face.name == "fxh_F2" and face._frames == t and (face.fps, face._denominator) == (25, 1)
        assert face.uuid == "$" + device_id_of("fxh_F2")  # pylivelinkface reads the id's length byte as a '$'
        for shape in FaceBlendShape:  # by name: float32-exact after the big-endian round trip
            assert np.float32(face.get_blendshape(shape)) == cols[t, LIVE_LINK_COLUMNS.index(shape.name)], shape
        by_layout = documented(packet)
        assert {k: by_layout[k] for k in ("version", "device", "subject", "frame", "sub", "rate", "count")} == {
            "version": 6, "device": device_id_of("fxh_F2"), "subject": "fxh_F2", "frame": t, "sub": 0.0,
            "rate": (25, 1), "count": 61}
        jaw = [by_layout["values"][i] for i in (15, 16, 21, 22)]  # Unreal's order: JawLeft, JawRight, MouthLeft, …
        assert jaw == [cols[t, LIVE_LINK_COLUMNS.index(n)] for n in ("JawLeft", "JawRight", "MouthLeft", "MouthRight")]
    assert [np.float32(PyLiveLinkFace.decode(p)[1].get_blendshape(FaceBlendShape.JawOpen)) for p in packets] == \
        list(weights[:, names.index("jawOpen")])


def test_real_time_sending_keeps_the_frame_rate_and_counts_what_comes_late():
    cols = np.zeros((6, 61), np.float32)
    with receiver() as rx, LiveLinkSender("localhost", rx.getsockname()[1], "s", 50) as tx:
        start = time.monotonic()
        tx.send(cols)  # queued: the player sends them while the producer goes on
        tx.close()  # waits until the last has left
        took = time.monotonic() - start
        assert [documented(rx.recv(2048))["frame"] for _ in range(6)] == [0, 1, 2, 3, 4, 5]
    assert took >= 5 / 50 and tx.result().late == 0  # frame k leaves k/fps after the first
    with receiver() as rx, LiveLinkSender("localhost", rx.getsockname()[1], "s", 50) as tx:
        tx.send(cols[:1])
        time.sleep(0.2)  # the producer falls behind: frame 1 was due 20 ms after frame 0
        tx.send(cols[1:3])
    assert (tx.result().frames, tx.result().late) == (3, 2)


def test_a_socket_error_of_the_player_reaches_the_producer():
    tx = LiveLinkSender("255.255.255.255", 11111, "s", 50)  # broadcast, which a socket may not send without asking
    tx.send(np.zeros((1, 61), np.float32))
    with pytest.raises(PermissionError):
        tx.close()
    with pytest.raises(PermissionError), LiveLinkSender("255.255.255.255", 11111, "s", 50, realtime=False) as tx:
        tx.send(np.zeros((1, 61), np.float32))


def test_a_receiver_not_listening_loses_the_packets_without_an_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with LiveLinkSender("127.0.0.1", port, "s", 30, realtime=False) as tx:
        tx.send(np.zeros((5, 61), np.float32))
        assert tx.sent == 5


def test_bad_addresses_and_names_are_one_line_each():
    assert parse_address("10.0.0.5:11111") == ("10.0.0.5", 11111)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for text, message in (
            ("localhost", "'localhost' is not HOST:PORT (Live Link Face's port is 11111)"),
            ("localhost:", "'localhost:' is not HOST:PORT (Live Link Face's port is 11111)"),
            (":11111", "':11111' is not HOST:PORT (Live Link Face's port is 11111)"),
            ("localhost:-1", "'localhost:-1' is not HOST:PORT (Live Link Face's port is 11111)"),
            ("localhost:0", "'localhost:0': port 0 is outside 1 … 65535"),
            ("localhost:65536", "'localhost:65536': port 65536 is outside 1 … 65535")):
        with pytest.raises(UsageError) as e:
            parse_address(text)
        assert str(e.value) == message
    with pytest.raises(UsageError) as e:
        LiveLinkSender("no-such-host.invalid", 11111, "s", 25)
    assert str(e.value).startswith("Live Link host 'no-such-host.invalid' does not resolve (")
    with pytest.raises(UsageError) as e:
        LiveLinkSender("127.0.0.1", 70000, "s", 25)
    assert str(e.value) == "Live Link port 70000 is outside 1 … 65535"
    for subject, size in (("", 0), ("é" * 129, 258)):
        with pytest.raises(UsageError) as e:
            LiveLinkSender("127.0.0.1", 11111, subject, 25)
        assert str(e.value) == f"the Live Link subject name {subject!r} must be 1 to 256 bytes of UTF-8, not {size}"
    with pytest.raises(UsageError) as e:
        LiveLinkSender("127.0.0.1", 11111, "s", float("nan"))
    assert str(e.value) == "the frame rate must be a finite number above 0, not nan"


def test_fxh_data_export_refuses_a_vertex_dataset_in_one_line(prepared, tmp_path):
    r = cli("export", prepared, "--format", "livelink", "--key", "F1_41", "-o", str(tmp_path / "take"))
    assert r.returncode == 2 and one_line(r.stderr) == (
        f"fxh-data export: error: {prepared}: livelink writes ARKit-52 weights, and this dataset's motion is "
        "vertices: 23370 of topology biwi (fxh-data fit makes a weights dataset of it with a rig)")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> str:
    """fxh-train's run (the tiny encoder, one epoch) on a vertex table of one small face (kit.small_face,
    30 vertices; synthetic), a train and a validation sequence."""
    from kit import FACES, TEMPLATE, frames_around, noise_audio, obj_bytes, wav_bytes

    from fxh_cli.train import main as train_main
    from fxh_data.prepare.pipeline import PrepareOptions, prepare

    root = tmp_path_factory.mktemp("vertex")
    (root / "face.obj").write_bytes(obj_bytes(TEMPLATE, FACES))
    lines = ["subject,sequence,frames,audio,template,fps,split"]
    for i, (seq, split, frames) in enumerate((("a", "train", 20), ("b", "val", 16))):
        np.save(root / f"{seq}.npy", frames_around(TEMPLATE, frames, seed=i))
        (root / f"{seq}.wav").write_bytes(wav_bytes(noise_audio(frames / 25, 16000, seed=i), 16000))
        lines.append(f"F3,{seq},{seq}.npy,{seq}.wav,face.obj,25,{split}")
    (root / "LIST.csv").write_text("\n".join(lines) + "\n")
    prepare([str(root / "LIST.csv")], str(root / "ds"), PrepareOptions(corpus="table", progress=False))
    out = str(root / "run")
    assert train_main([str(root / "ds"), "-o", out, "--epochs", "1", "--encoder", "tiny", "--lr", "1e-3", "--freeze",
                       "all", "--gru-hidden", "16", "--device", "cpu", "--quiet"]) == 0
    return out


def test_fxh_predict_live_link_refusals_are_one_line_each(run, tmp_path, capsys):
    from fxh_cli.predict import main as predict_main
    from fxh_data.assets import SPEECH_WAV

    out = str(tmp_path / "s.npy")
    for options, line in (
            (["--live-link", "127.0.0.1:11111"], "--live-link goes with --stream"),
            (["--stream", "--live-link-subject", "me"], "--live-link-subject, --live-link-unpaced and --rig go "
                                                        "with --live-link"),
            (["--stream", "--live-link", "127.0.0.1:0"], "argument --live-link: '127.0.0.1:0': port 0 is outside "
                                                         "1 … 65535"),
            (["--stream", "--live-link", "127.0.0.1"], "argument --live-link: '127.0.0.1' is not HOST:PORT (Live "
                                                       "Link Face's port is 11111)")):
        with pytest.raises(SystemExit) as exit_:
            predict_main([run, SPEECH_WAV, "-o", out, *options])
        assert exit_.value.code == 2
        assert capsys.readouterr().err == f"fxh-predict: error: {line} (see fxh-predict --help)\n"
    assert predict_main([run, SPEECH_WAV, "-o", out, "--stream", "--live-link", "no-such-host.invalid:11111"]) == 2
    assert one_line(capsys.readouterr().err).startswith(
        "fxh-predict: error: Live Link host 'no-such-host.invalid' does not resolve (")
    assert predict_main([run, SPEECH_WAV, "-o", out, "--stream", "--live-link", "127.0.0.1:11111"]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-predict: error: {run}: the model predicts vertices, not ARKit-52 weights: give --rig RIG to fit the "
        "weights to its frames")
    assert os.listdir(tmp_path) == []


def write_arkit_rig(path: str, vertices: int, seed: int = 5, missing: str | None = None) -> None:
    """A synthetic Audio2Face-3D blendshape .npz (fxh_data.motion.rig's third form): a zero neutral and a
    random delta for each ARKit channel (but ``missing``), in raw units."""
    rng = np.random.default_rng(seed)
    names = [n for n in ARKIT52 if n != missing]
    deltas = {n: rng.normal(0, 1, (vertices, 3)).astype(np.float32) for n in names}
    np.savez(path, poseNames=np.array(["neutral", *names]), neutral=np.zeros((vertices, 3), np.float32), **deltas)


def test_fxh_predict_streams_rig_fitted_weights_to_a_live_link_receiver(run, tmp_path, capsys):
    from kit import noise_audio, wav_bytes

    from fxh_cli.predict import main as predict_main
    from fxh_data.motion.fit import fit_weights
    from fxh_data.motion.rig import load_rig

    wav, out, rig = tmp_path / "speech.wav", str(tmp_path / "s.npy"), str(tmp_path / "bs_skin.npz")
    wav.write_bytes(wav_bytes(noise_audio(2.0, 16000), 16000))
    write_arkit_rig(rig, len(TEMPLATE))
    packets: list[bytes] = []
    with receiver() as rx:
        rx.settimeout(120)  # the model loads, the rig reads, then the first frame comes
        port = rx.getsockname()[1]

        def read() -> None:
            while len(packets) < 50:
                packets.append(rx.recv(2048))

        reading = threading.Thread(target=read)
        reading.start()
        assert predict_main([run, str(wav), "-o", out, "--subject", "F3", "--stream", "--chunk-s", "0.4",
                             "--live-link", f"127.0.0.1:{port}", "--live-link-subject", "Face F3",
                             "--rig", rig, "--live-link-unpaced", "--json"]) == 0
        reading.join()
    r = json.loads(capsys.readouterr().out)
    frames = np.load(out)
    assert r["frames"] == len(frames) == len(packets) == 50
    fitted = fit_weights(load_rig(rig).ordered(ARKIT52), frames)  # the .npy's frames, fitted at once
    assert r["live_link"] == {
        "host": "127.0.0.1", "port": port, "address": "127.0.0.1", "subject": "Face F3",
        "device_id": device_id_of("Face F3"), "fps": 25, "realtime": False, "frames": 50, "late": 0,
        "rig": {"path": rig, "sha256": load_rig(rig).sha256, "residual_max": pytest.approx(fitted.residual.max()),
                "residual_mean": pytest.approx(fitted.residual.mean())}}
    for t, packet in enumerate(packets):
        ok, face = PyLiveLinkFace.decode(packet)
        assert ok and face.name == "Face F3" and face._frames == t and (face.fps, face._denominator) == (25, 1)
        got = np.array([face.get_blendshape(FaceBlendShape[n]) for n in ARKIT52], np.float32)
        # fitted group by group as they streamed: the same QP, its float rounding that of other batch sizes
        np.testing.assert_allclose(got, fitted.weights[t], rtol=0, atol=1e-5)
        assert [face.get_blendshape(FaceBlendShape[n]) for n in LIVE_LINK_COLUMNS[52:]] == [0.0] * 9


@pytest.fixture(scope="module")
def arkit_dataset(tmp_path_factory) -> tuple[str, np.ndarray]:
    """A prepared dataset of ARKit-52 weights (a table corpus, one sequence at 25 fps, its .npy's columns
    in Apple's spelling and shuffled): the folder, and the sample's weights in Live Link order."""
    from fxh_data.prepare.pipeline import PrepareOptions, prepare

    folder = tmp_path_factory.mktemp("arkit")
    weights, names = apple_named(seed=11, t=20)
    np.save(folder / "take.npy", weights)
    (folder / "names.txt").write_text("\n".join(names) + "\n")
    sf.write(folder / "take.wav", np.random.default_rng(1).normal(0, 0.1, 12800), 16000)  # 0.8 s: 20 frames
    (folder / "LIST.csv").write_text("subject,sequence,motion,channels,audio,fps\nS1,take,take.npy,names.txt,"
                                     "take.wav,25\n")
    out = str(folder / "ds")
    prepare([str(folder / "LIST.csv")], out, PrepareOptions(corpus="table", fps=25, progress=False))
    order = [names.index(n[0].lower() + n[1:]) for n in ARKIT52]
    return out, weights[:, order]


def test_fxh_data_export_writes_a_weights_samples_take_and_a_predictions(arkit_dataset, tmp_path):
    ds, weights = arkit_dataset
    r = cli("export", ds, "--format", "livelink", "--key", "S1_S_take", "-o", str(tmp_path / "take"))
    assert r.returncode == 0, r.stderr
    assert r.stdout == (f"wrote {tmp_path / 'take.csv'} (20 frames at 25 fps, Live Link Face's CSV of the 52 ARKit "
                        "weights; head and eye rotations: none)\n")
    with open(tmp_path / "take.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert ",".join(rows[0]) == APP_HEADER and len(rows) == 21
    assert [r[2:54] for r in rows[1:]] == [[f"{float(w):.10f}" for w in frame] for frame in weights]
    assert [r[0] for r in rows[1:3]] == ["00:00:00:00.000", "00:00:00:01.000"]
    # a prediction of the dataset's channels, (T, C) in its order
    np.save(tmp_path / "pred.npy", weights[::-1].copy())
    r = cli("export", ds, "--format", "livelink", "--npy", str(tmp_path / "pred.npy"), "-o",
            str(tmp_path / "pred.csv"), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"format": "livelink", "table": str(tmp_path / "pred.csv"), "frames": 20,
                                    "fps": 25, "rotations": []}
    with open(tmp_path / "pred.csv", newline="") as f:
        assert [r[2:54] for r in list(csv.reader(f))[1:]] == [[f"{float(w):.10f}" for w in fr] for fr in weights[::-1]]
    np.save(tmp_path / "wide.npy", np.zeros((20, 53), np.float32))
    r = cli("export", ds, "--format", "livelink", "--npy", str(tmp_path / "wide.npy"), "-o", str(tmp_path / "w"))
    assert r.returncode == 2 and one_line(r.stderr) == (
        f"fxh-data export: error: {tmp_path / 'wide.npy'}: shape (20, 53), expected (T, 52)")


def weights_run_of(root, names: list[str], channel_set: str = "arkit52") -> str:
    """fxh-train's run (the tiny encoder, one epoch) on a table of random weights named ``names``
    (synthetic) of ``channel_set``, a train and a validation sequence of one subject."""
    from kit import noise_audio, wav_bytes

    from fxh_cli.train import main as train_main
    from fxh_data.prepare.pipeline import PrepareOptions, prepare

    corpus = root / "corpus"
    corpus.mkdir()
    (corpus / "names.txt").write_text("\n".join(names) + "\n")
    lines = ["subject,sequence,motion,channels,audio,fps,split,channel_set"]
    for i, (seq, split, frames) in enumerate((("a", "train", 20), ("b", "val", 16))):
        np.save(corpus / f"{seq}.npy", np.random.default_rng(i).uniform(0, 1, (frames, len(names))).astype(np.float32))
        (corpus / f"{seq}.wav").write_bytes(wav_bytes(noise_audio(frames / 25, 16000, seed=i), 16000))
        lines.append(f"S1,{seq},{seq}.npy,names.txt,{seq}.wav,25,{split},{channel_set}")
    (corpus / "LIST.csv").write_text("\n".join(lines) + "\n")
    prepare([str(corpus / "LIST.csv")], str(root / "ds"), PrepareOptions(corpus="table", progress=False))
    run = str(root / "run")
    assert train_main([str(root / "ds"), "-o", run, "--epochs", "1", "--encoder", "tiny", "--lr", "1e-3", "--freeze",
                       "all", "--gru-hidden", "16", "--device", "cpu", "--quiet"]) == 0
    return run


def test_fxh_predict_streams_a_weights_models_own_weights_to_a_live_link_receiver(tmp_path, capsys):
    from kit import noise_audio, wav_bytes

    from fxh_cli.predict import main as predict_main
    from fxh_model.inference.files import read_channels

    run = weights_run_of(tmp_path, [n.lower() for n in ARKIT52[::-1]])  # another order, another case
    wav, out = tmp_path / "speech.wav", str(tmp_path / "w.npy")
    wav.write_bytes(wav_bytes(noise_audio(1.2, 16000, seed=4), 16000))  # 30 frames
    capsys.readouterr()
    with receiver() as rx:
        port = rx.getsockname()[1]
        assert predict_main([run, str(wav), "-o", out, "--stream", "--chunk-s", "0.3", "--live-link",
                             f"localhost:{port}", "--quiet"]) == 0
        packets = [rx.recv(2048) for _ in range(30)]
    line = capsys.readouterr().out
    # late: frames the predictor delivered after their time (it computes while they play; a busy machine lags)
    assert re.search(f"; sent 30 frames to Live Link localhost:{port} as subject fxh \\(at the frame rate"
                     "(, [0-9]+ late)?\\)\n$", line), line
    weights, names = np.load(out), read_channels(out)
    assert weights.shape == (30, 52)
    for t, packet in enumerate(packets):
        ok, face = PyLiveLinkFace.decode(packet)
        assert ok and face.name == "fxh" and face._frames == t
        for column, name in enumerate(names):  # by name, float32-exact
            shape = FaceBlendShape[next(n for n in ARKIT52 if n.lower() == name.lower())]
            assert np.float32(face.get_blendshape(shape)) == weights[t, column], (t, name)


def test_fxh_predict_refuses_a_weights_model_without_the_arkit_channels_in_one_line(tmp_path, capsys):
    from fxh_cli.predict import main as predict_main
    from fxh_data.assets import SPEECH_WAV

    run = weights_run_of(tmp_path, ["smile", "frown", "blink"], "custom")
    capsys.readouterr()
    out = str(tmp_path / "x.npy")
    assert predict_main([run, SPEECH_WAV, "-o", out, "--stream", "--live-link", "127.0.0.1:11111"]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-predict: error: {run} (the model's channels): channel 'smile' is not in the arkit52 set")
    assert predict_main([run, SPEECH_WAV, "-o", out, "--stream", "--live-link", "127.0.0.1:11111", "--rig",
                         str(tmp_path / "corpus" / "a.npy")]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-predict: error: {tmp_path / 'corpus' / 'a.npy'}: not a rig: expected a folder of OBJs or a .gltf, "
        ".glb, .npz file")
    write_arkit_rig(str(tmp_path / "rig.npz"), 30)
    assert predict_main([run, SPEECH_WAV, "-o", out, "--stream", "--live-link", "127.0.0.1:11111", "--rig",
                         str(tmp_path / "rig.npz")]) == 2
    assert one_line(capsys.readouterr().err) == (
        f"fxh-predict: error: --rig fits weights to a vertex model's frames; {run} predicts weights")
    assert not os.path.exists(out)
