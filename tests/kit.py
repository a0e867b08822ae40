"""Builds small corpora by hand for the tests, by routes independent of fxh's own writers."""

from __future__ import annotations

import io
import struct
import tarfile

import numpy as np
import soundfile as sf


def vl_bytes(frame: np.ndarray) -> bytes:
    """A .vl frame written with struct, not with fxh's codec."""
    flat = [float(x) for x in np.asarray(frame, np.float32).ravel()]
    return struct.pack("<I", len(flat) // 3) + struct.pack(f"<{len(flat)}f", *flat)


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, unreferenced_extra: int = 0) -> bytes:
    """OBJ with vt/vn lines and f v/vt/vn faces, like BIWI's templates."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices, np.float64).tolist()]
    lines += ["vt 0.5 0.5", "vn 0 0 1"]
    lines += [f"f {a + 1}/1/1 {b + 1}/1/1 {c + 1}/1/1" for a, b, c in np.asarray(faces).tolist()]
    return ("\n".join(lines) + "\n").encode()


def wav_bytes(samples: np.ndarray, rate: int, subtype: str = "PCM_16") -> bytes:
    buf = io.BytesIO()
    sf.write(buf, samples, rate, subtype=subtype, format="WAV")
    return buf.getvalue()


def tar_bytes(members: dict[str, bytes], order: list[str] | None = None, gz: bool = False) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
        for name in order or list(members):
            info = tarfile.TarInfo(name)
            info.size = len(members[name])
            tf.addfile(info, io.BytesIO(members[name]))
    return buf.getvalue()


def write_tgz(path: str, members: dict[str, bytes]) -> None:
    with open(path, "wb") as f:
        f.write(tar_bytes(members, gz=True))


def small_face(seed: int = 0, n: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """A small random mesh in mm-like units: vertices (n, 3) float64, triangles (n-2, 3)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 50, (n, 3)) + [10.0, -20.0, 700.0]
    faces = np.array([[0, i, i + 1] for i in range(1, n - 1)])
    return v, faces


def frames_around(template: np.ndarray, t: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (template[None] + rng.normal(0, 2, (t,) + template.shape)).astype(np.float32)


def noise_audio(seconds: float, rate: int, seed: int = 2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 0.3 * np.sin(np.linspace(0, 200 * seconds, int(seconds * rate))) + 0.01 * rng.standard_normal(int(seconds * rate))
