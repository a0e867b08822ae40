"""Live Link Face, Epic's iPhone app: its CSV recordings and its UDP stream of ARKit weights.

Both carry 61 numbers a frame: the 52 ARKit weights then the 9 head and eye rotations
(``channels.LIVE_LINK_ROTATIONS``, radians). fxh has weights only, so the rotations are zero
unless the source names them too. Channels are matched by name (``live_link_columns``), never by
position: the CSV and the packet put them in different orders.

CSV (``write_live_link_csv``), as the app writes a take (a recording, e.g. DaVinkie/thesis-master
``livelink-data/takes/20220401_MySlate_1/MySlate_1_Vislabs_iPhone.csv``; the same header in
nmfisher/blender_livelinkface's ``LIVE_LINK_FACE_HEADER``): the header ``Timecode,BlendShapeCount,``
then the 52 names in ``ARKIT52``'s order (``…,JawForward,JawRight,JawLeft,…,MouthPucker,MouthRight,
MouthLeft,…``) and the 9 rotations; a row a frame: the timecode ``HH:MM:SS:FF.mmm`` (FF the frame
within the second, .mmm its fraction), ``61``, and the 61 numbers with 10 decimals (a weight is
written to within 5e-11). The frames here start at 00:00:00:00.000, at the sequence's rate.

UDP (``encode_packet``, ``LiveLinkSender``): one datagram a frame, as Unreal's AppleARKitFaceSupport
plugin sends and reads them (``FAppleARKitLiveLinkRemotePublisher::PublishBlendShapes`` and
``FAppleARKitLiveLinkRemoteListener::Tick`` in ``AppleARKitLiveLinkSource.cpp``, packet version 6,
serialised by ``FNboSerializeToBuffer``: network byte order), all big-endian:

    uint8   packet version, 6
    int32   device id length, then its UTF-8 bytes (the app sends a 36-character UUID)
    int32   subject name length, then its UTF-8 bytes (the Live Link subject)
    int32   frame number; float32 sub-frame; int32, int32 frame rate numerator, denominator
    uint8   blend shape count, 61 (Unreal drops a packet with another count)
    float32 × 61, in Unreal's ``EARFaceBlendShape`` order (``PACKET_ORDER``: ``JawLeft`` before
            ``JawRight``, ``MouthLeft`` before ``MouthRight``, unlike the CSV), rotations last

The pylivelinkface package (0.1, JimWest/PyLiveLinkFace) writes and reads the same bytes (it
writes the version byte and the id's length as a little-endian 6 and a ``$`` before the UUID).
"""

from __future__ import annotations

import math
import queue
import socket
import struct
import threading
import time
import uuid
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from fxh_data.errors import InputError, UsageError
from fxh_data.io.atomic import write_bytes
from fxh_data.motion.channels import ARKIT52, LIVE_LINK_ROTATIONS, ChannelSet, names_in, order_into

LIVE_LINK_COLUMNS: tuple[str, ...] = ARKIT52 + LIVE_LINK_ROTATIONS  # the CSV's order of the 61
CSV_HEADER: tuple[str, ...] = ("Timecode", "BlendShapeCount", *LIVE_LINK_COLUMNS)
CSV_DECIMALS = 10  # the app writes every number with 10 decimals

# Unreal's EARFaceBlendShape (AugmentedReality/Public/ARTypes.h), the packet's order of the 61: the
# CSV's, but for the left shape of the jaw and of the mouth before the right one
_ENUM_SWAPS = {"JawRight": "JawLeft", "JawLeft": "JawRight", "MouthRight": "MouthLeft", "MouthLeft": "MouthRight"}
PACKET_ORDER: tuple[str, ...] = tuple(_ENUM_SWAPS.get(n, n) for n in ARKIT52) + LIVE_LINK_ROTATIONS
PACKET_VERSION = 6  # BLEND_SHAPE_PACKET_VER: FQualifiedFrameTime frame times
PACKET_SHAPES = len(PACKET_ORDER)  # 61: the count Unreal's receiver requires
MAX_NAME_BYTES = 256  # the room Unreal's receiver keeps for each of the subject name and the device id
DEFAULT_PORT = 11111  # Live Link Face's and Unreal's default
RATE_DENOMINATOR = 1001  # the largest frame rate denominator tried (NTSC's 30000/1001)
QUEUE_S = 5.0  # seconds of frames a real-time sender holds for its player before send blocks
POLL_S = 0.1  # how often a blocked send looks whether the player stopped on an error
DEVICE_NAMESPACE = uuid.UUID("6f1e4c1a-3d0b-5b6e-9a51-2f0c8e7d4b11")  # fxh's device ids: uuid5(this, subject)

# the column of LIVE_LINK_COLUMNS that each packet slot carries
_PACKET_FROM_COLUMNS = order_into(LIVE_LINK_COLUMNS, ChannelSet("live link packet", PACKET_ORDER), "livelink")


def check_live_link_channels(names: tuple[str, ...] | list[str], source: str) -> list[int]:
    """The columns of the channels ``names`` that hold the 52 ARKit weights and then the head and
    eye rotations the source names (``ARKIT52 + names_in(names, LIVE_LINK_ROTATIONS)`` order);
    InputError naming ``source`` and the channel for one that is neither, one given twice, or an
    ARKit one missing."""
    return order_into(names, ChannelSet("arkit52", ARKIT52 + names_in(names, LIVE_LINK_ROTATIONS)), source)


def live_link_columns(weights: np.ndarray, names: tuple[str, ...] | list[str], source: str) -> np.ndarray:
    """(T, C) weights whose columns are the channels ``names`` → (T, 61) float32 in
    ``LIVE_LINK_COLUMNS`` order: the 52 ARKit weights, matched by name (case aside), then the head
    and eye rotations, those the source names, zero for the others. InputError naming ``source``
    and the channel for a channel that is neither, one given twice, or an ARKit one missing."""
    w = np.asarray(weights)
    if w.ndim != 2 or w.shape[1] != len(names):
        raise InputError(source, f"weights of shape {w.shape} for {len(names)} channel names")
    rotations = names_in(names, LIVE_LINK_ROTATIONS)
    order = check_live_link_channels(names, source)
    out = np.zeros((len(w), len(LIVE_LINK_COLUMNS)), np.float32)
    out[:, :len(ARKIT52)] = w[:, order[:len(ARKIT52)]]
    for name, column in zip(rotations, order[len(ARKIT52):], strict=True):
        out[:, len(ARKIT52) + LIVE_LINK_ROTATIONS.index(name)] = w[:, column]
    bad = np.argwhere(~np.isfinite(out))
    if len(bad):
        t, c = bad[0]
        raise InputError(source, f"frame {t}: {LIVE_LINK_COLUMNS[c]} is not a finite number")
    return out


def _rate(fps: float) -> Fraction:
    if not (math.isfinite(fps) and fps > 0):
        raise UsageError(f"the frame rate must be a finite number above 0, not {fps!r}")
    return Fraction(fps).limit_denominator(RATE_DENOMINATOR)


def timecode(frame: int, fps: float) -> str:
    """Frame ``frame`` (0 at 00:00:00:00) of a sequence at ``fps`` as Live Link Face writes it:
    ``HH:MM:SS:FF.mmm``, FF the frame within the second and .mmm its fraction (000 at a whole
    rate)."""
    rate = _rate(fps)
    seconds = Fraction(frame) / rate
    whole = math.floor(seconds)
    ms = round((seconds - whole) * rate * 1000)  # the frame within the second, in thousandths
    return f"{whole // 3600:02d}:{whole // 60 % 60:02d}:{whole % 60:02d}:{ms // 1000:02d}.{ms % 1000:03d}"


def write_live_link_csv(path: str, columns: np.ndarray, fps: float) -> int:
    """Write (T, 61) ``columns`` (``live_link_columns``' order) at ``fps`` to ``path`` as a Live
    Link Face CSV take (module docstring), atomically; returns T."""
    cols = np.asarray(columns, np.float64)
    if cols.ndim != 2 or cols.shape[1] != len(LIVE_LINK_COLUMNS):
        raise ValueError(f"write_live_link_csv takes (T, {len(LIVE_LINK_COLUMNS)}) columns, not {cols.shape}")
    count = str(len(LIVE_LINK_COLUMNS))
    lines = [",".join(CSV_HEADER)]
    for t, row in enumerate(cols):
        lines.append(",".join((timecode(t, fps), count, *(f"{v:.{CSV_DECIMALS}f}" for v in row))))
    write_bytes(path, ("\n".join(lines) + "\n").encode("ascii"))
    return len(cols)


def _name_bytes(what: str, text: str) -> bytes:
    data = text.encode("utf-8")
    if not 0 < len(data) <= MAX_NAME_BYTES:
        raise UsageError(f"the Live Link {what} {text!r} must be 1 to {MAX_NAME_BYTES} bytes of UTF-8, "
                         f"not {len(data)}")
    return data


def device_id_of(subject: str) -> str:
    """fxh's device id for ``subject``: a 36-character UUID, the same on every run (Unreal tells
    sources apart by it)."""
    return str(uuid.uuid5(DEVICE_NAMESPACE, subject))


def encode_packet(columns: np.ndarray, frame: int, fps: float, subject: str, device_id: str) -> bytes:
    """One frame's (61,) ``columns`` (``live_link_columns``' order) as a Live Link Face packet
    (module docstring): frame number ``frame``, sub-frame 0, the rate ``fps`` as a fraction."""
    values = np.asarray(columns, np.float32)
    if values.shape != (len(LIVE_LINK_COLUMNS),):
        raise ValueError(f"encode_packet takes ({len(LIVE_LINK_COLUMNS)},) columns, not {values.shape}")
    rate = _rate(fps)
    dev, name = _name_bytes("device id", device_id), _name_bytes("subject name", subject)
    return b"".join((
        struct.pack(">Bi", PACKET_VERSION, len(dev)), dev, struct.pack(">i", len(name)), name,
        struct.pack(">ifiiB", frame, 0.0, rate.numerator, rate.denominator, PACKET_SHAPES),
        values[_PACKET_FROM_COLUMNS].astype(">f4").tobytes(),
    ))


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for an IPv6 address) → (host, port); UsageError for another
    form or a port outside 1 … 65535."""
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or not port.isdigit():
        raise UsageError(f"{text!r} is not HOST:PORT (Live Link Face's port is {DEFAULT_PORT})")
    if not 1 <= int(port) <= 65535:
        raise UsageError(f"{text!r}: port {int(port)} is outside 1 … 65535")
    return host, int(port)


def resolve(host: str, port: int) -> tuple:
    """``socket.getaddrinfo``'s first datagram address for ``host``:``port`` (family, type,
    protocol, canonical name, address); UsageError for a port outside 1 … 65535 or a host that
    does not resolve."""
    if not 1 <= port <= 65535:
        raise UsageError(f"Live Link port {port} is outside 1 … 65535")
    try:
        return socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except (socket.gaierror, UnicodeError) as exc:
        raise UsageError(f"Live Link host {host!r} does not resolve ({exc})") from None


@dataclass(frozen=True)
class LiveLinkSent:
    """What a ``LiveLinkSender`` sent: ``frames`` packets to ``host``:``port`` (``address``, as
    resolved) for ``subject`` from ``device_id`` at ``fps``; ``realtime``: paced at the frame rate;
    ``late``: frames sent more than a frame after their time."""

    host: str
    port: int
    address: str
    subject: str
    device_id: str
    fps: float
    realtime: bool
    frames: int
    late: int


class LiveLinkSender:
    """Send frames to a Live Link Face receiver (Unreal's Live Link, source "Apple ARKit"; any
    reader of the packet) at ``host``:``port`` over UDP, one packet a frame, as ``subject``.

    ``realtime``: played out at the frame rate by a thread of its own, frame k k/fps seconds
    after the first, so that the producer (the streaming predictor) computes the next frames
    while these play; ``send`` queues them (at most ``QUEUE_S`` seconds ahead: it blocks beyond)
    and ``close`` waits until the last has left. A frame the producer delivers after its time
    leaves at once and counts as ``late`` (more than a frame behind). Otherwise each frame is
    sent as ``send`` gets it.

    UsageError for a port outside 1 … 65535 or a host that does not resolve. A receiver that is
    not listening is no error (UDP: the packets are lost, as the app's are); an error of the
    socket (a host it may not send to) is raised by the ``send`` or ``close`` after it."""

    def __init__(self, host: str, port: int, subject: str, fps: float, realtime: bool = True,
                 device_id: str | None = None) -> None:
        self.fps, self.period = fps, 1 / float(_rate(fps))
        self.subject, self.device_id = subject, device_id or device_id_of(subject)
        _name_bytes("subject name", subject)  # told now, not at the first frame
        _name_bytes("device id", self.device_id)
        family, kind, proto, _, self.address = resolve(host, port)
        self.host, self.port, self.realtime = host, port, realtime
        self.sent = self.late = 0
        self._socket = socket.socket(family, kind, proto)
        self._failure: BaseException | None = None
        self._abandoned = False
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(max(1, round(QUEUE_S / self.period)))
        self._player = threading.Thread(target=self._play, name="live-link", daemon=True) if realtime else None
        if self._player is not None:
            self._player.start()

    def send(self, columns: np.ndarray) -> None:
        """Send (n, 61) ``columns`` (``live_link_columns``' order), a packet a frame, numbered on
        from the frames sent before."""
        for row in np.array(columns, np.float32).reshape(-1, len(LIVE_LINK_COLUMNS)):
            if self._player is None:
                self._send(row)
            else:
                self._put(row)

    def _send(self, row: np.ndarray) -> None:
        self._socket.sendto(encode_packet(row, self.sent, self.fps, self.subject, self.device_id), self.address)
        self.sent += 1

    def _put(self, item: np.ndarray | None) -> None:
        """Queue ``item`` for the player, raising its error where it stopped on one."""
        while True:
            if self._failure is not None:
                raise self._failure
            try:
                self._queue.put(item, timeout=POLL_S)
                return
            except queue.Full:
                continue

    def _play(self) -> None:
        start = None
        try:
            while (row := self._queue.get()) is not None:
                if self._abandoned:
                    continue
                start = time.monotonic() if start is None else start
                due = start + self.sent * self.period
                while (wait := due - time.monotonic()) > 0:
                    time.sleep(wait)
                if time.monotonic() > due + self.period:
                    self.late += 1
                self._send(row)
        except BaseException as exc:  # the socket's: raised to the producer
            self._failure = exc

    def result(self) -> LiveLinkSent:
        """What was sent (after ``close``: everything)."""
        return LiveLinkSent(self.host, self.port, str(self.address[0]), self.subject, self.device_id, self.fps,
                            self.realtime, self.sent, self.late)

    def close(self, abandon: bool = False) -> None:
        """Wait until every frame queued has left (``abandon``: drop those not sent yet), then
        close the socket; the player's error, if it had one, is raised."""
        try:
            if self._player is not None and self._player.is_alive():
                self._abandoned = abandon
                self._put(None)
                self._player.join()
            if self._failure is not None:
                raise self._failure
        finally:
            self._socket.close()

    def __enter__(self) -> LiveLinkSender:
        return self

    def __exit__(self, kind, exc, traceback) -> None:
        self.close(abandon=exc is not None)
