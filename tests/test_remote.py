"""A prepared dataset served over HTTP by a loopback server the test starts: read through the cache
bit for bit as the folder, a second open fetches no shard, and every fault in transit (a flipped
byte, a truncated or overlong response, a resealed manifest) is one line naming the URL and the
member, with nothing unverified left in the cache under a final name."""

import functools
import gzip
import http.server
import importlib.util
import json
import os
import pickle
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("fsspec")
pytest.importorskip("aiohttp")

from kit import PRINT_PEAK_KIB  # noqa: E402
from readme_code import readme_python  # noqa: E402

from fxh_data.dataset.manifest import MANIFEST_LIMIT, MAX_NESTING, load_manifest  # noqa: E402
from fxh_data.dataset.reader import PreparedDataset  # noqa: E402
from fxh_data.dataset.remote import (  # noqa: E402
    CACHE_ENV,
    MAX_REDIRECTS,
    MIN_RATE,
    TIMEOUT_ENV,
    RemoteFile,
    local_folder,
    receive,
    remote_files,
)
from fxh_data.dataset.shards import BLOCK, TarMember, read_tar_index  # noqa: E402
from fxh_data.dataset.validate import validate  # noqa: E402
from fxh_data.errors import DatasetError  # noqa: E402

DATASET = "ds"  # the prepared fixture's folder name under the served root


class _Handler(http.server.SimpleHTTPRequestHandler):
    """Serves the folder; ``server.faults`` maps a path to (body, announced Content-Length) served
    instead of the file; ``server.requests`` records (method, path) of every request."""

    def log_message(self, *args) -> None:  # no request lines on stderr
        pass

    def _fault(self, send_body: bool) -> bool:
        self.server.requests.append((self.command, self.path))
        fault = self.server.faults.get(self.path)
        if fault is None:
            return False
        body, length = fault
        self.send_response(200)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Length", str(length))
        self.end_headers()
        if send_body:
            self.wfile.write(body)
        self.close_connection = True  # a body shorter than announced ends with the connection
        return True

    def do_GET(self) -> None:
        if not self._fault(send_body=True):
            super().do_GET()

    def do_HEAD(self) -> None:
        if not self._fault(send_body=False):
            super().do_HEAD()


@pytest.fixture
def server(prepared):
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                          functools.partial(_Handler, directory=os.path.dirname(prepared)))
    srv.requests, srv.faults = [], {}
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    srv.url = f"http://127.0.0.1:{srv.server_port}/{DATASET}"
    yield srv
    srv.shutdown()
    srv.server_close()
    thread.join()


@pytest.fixture
def cache(tmp_path, monkeypatch) -> str:
    root = str(tmp_path / "cache")
    monkeypatch.setenv(CACHE_ENV, root)
    return root


def _manifest(folder: str) -> dict:
    with open(os.path.join(folder, "manifest.json"), "rb") as f:
        return json.load(f)


def _bytes(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def _cached_names(cache: str) -> list[str]:
    return sorted(os.path.relpath(os.path.join(d, n), cache) for d, _, names in os.walk(cache) for n in names)


def _shard_requests(srv) -> list:
    return [r for r in srv.requests if os.path.basename(r[1]).startswith("shard-")]


def test_a_url_reads_bit_for_bit_as_the_folder_and_a_second_open_fetches_no_shard(prepared, server, cache):
    local = PreparedDataset(prepared)
    remote = PreparedDataset(server.url + "/")
    manifest = _manifest(prepared)
    assert remote.folder == os.path.join(cache, manifest["manifest_sha256"])
    # every file byte for byte as served, and nothing else in the cache (no temporary file left)
    files = ["manifest.json", manifest["templates"]["file"], *(sh["name"] for sh in manifest["shards"])]
    assert _cached_names(cache) == sorted(os.path.join(manifest["manifest_sha256"], n) for n in files)
    for name in files:
        assert _bytes(os.path.join(remote.folder, name)) == _bytes(os.path.join(prepared, name)), name
    assert remote.keys() == local.keys()
    for key in local.keys():
        a, b = local[key], remote[key]
        for field in ("vertices", "audio", "audio_full", "template"):
            x, y = getattr(a, field), getattr(b, field)
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), (key, field)
        assert (a.subject, a.sentence, a.emotion, a.meta) == (b.subject, b.sentence, b.emotion, b.meta)
    assert len(_shard_requests(server)) >= len(manifest["shards"])  # the first open streamed them
    server.requests.clear()
    sent = pickle.loads(pickle.dumps(remote))  # as to a DataLoader worker: the cache folder, no download
    assert sent.folder == remote.folder and sent[0].vertices.tobytes() == local[0].vertices.tobytes()
    assert server.requests == []

    for verify in (False, True):  # sizes only, then every file hashed again: still nothing fetched but the manifest
        server.requests.clear()
        assert local_folder(server.url, verify=verify) == remote.folder
        assert {os.path.basename(path) for _, path in server.requests} == {"manifest.json"}
    assert local_folder(prepared) == prepared  # a path is not a URL: unchanged


def _served_with(server, name: str, body: bytes, length: int | None = None) -> str:
    path = f"/{DATASET}/{name}"
    server.faults[path] = (body, len(body) if length is None else length)
    return server.url + "/" + name


def _member_at(shard: str, offset: int) -> str:
    """The member whose data holds byte ``offset``, by the standard library's tar reader."""
    return next(name for name, start, size in read_tar_index(shard) if start <= offset < start + size)


def _assert_nothing_final(cache: str, name: str) -> None:
    """Neither the shard under its final name nor any temporary file is left in the cache."""
    left = [n for n in _cached_names(cache) if os.path.basename(n) == name or n.endswith(".partial")]
    assert left == []


@pytest.mark.parametrize("where", ["member data", "tar header", "end-of-archive block"])
def test_a_flipped_byte_names_the_url_and_the_member(prepared, server, cache, where):
    shard = _manifest(prepared)["shards"][1]["name"]
    data = bytearray(_bytes(os.path.join(prepared, shard)))
    _, start, size = read_tar_index(os.path.join(prepared, shard))[1]  # the second member
    header = start - BLOCK
    at = {"member data": start + size // 2, "tar header": header + 3, "end-of-archive block": len(data) - 100}[where]
    data[at] ^= 0x01
    url = _served_with(server, shard, bytes(data))
    with pytest.raises(DatasetError) as exc:
        local_folder(server.url)
    why = "sha256 differs from the manifest (corrupted in storage or on the way)"
    if where == "member data":
        assert str(exc.value) == f"{url}: member {_member_at(os.path.join(prepared, shard), at)}: {why}"
    elif where == "tar header":  # a byte of the member's name: the header's checksum fails
        assert str(exc.value) == f"{url}: bad tar header at byte {header} (bad checksum)"
    else:  # outside every member: the shard's own sha256
        assert str(exc.value) == f"{url}: {why}"
    _assert_nothing_final(cache, shard)


@pytest.mark.parametrize("chunk", [509, BLOCK, 1 << 16])
def test_any_chunking_of_the_stream_verifies_the_same(prepared, chunk):
    """Headers and members split anywhere across chunks (509: never on a block boundary)."""
    shard = next(f for f in remote_files(load_manifest(prepared)) if f.members)
    data = _bytes(os.path.join(prepared, shard.name))
    got = bytearray()
    receive((data[i:i + chunk] for i in range(0, len(data), chunk)), shard, shard.name, got.extend)
    assert got == data and len(shard.members) == len(read_tar_index(os.path.join(prepared, shard.name)))
    extra = TarMember("F9_99.json", 0, 0, "0" * 64)  # a member the manifest lists and the stream lacks
    wrong = RemoteFile(shard.name, shard.size, shard.sha256, {**shard.members, extra.name: extra})
    with pytest.raises(DatasetError, match=r"^x: member F9_99.json is not in the shard \(1 missing\)$"):
        receive((data[i:i + chunk] for i in range(0, len(data), chunk)), wrong, "x")


def test_a_truncated_file_names_the_member_it_stops_in(prepared, server, cache):
    shard = _manifest(prepared)["shards"][0]["name"]
    data = _bytes(os.path.join(prepared, shard))
    cut = len(data) // 2
    url = _served_with(server, shard, data[:cut])  # a short file, its length announced honestly
    with pytest.raises(DatasetError) as exc:
        local_folder(server.url)
    member = _member_at(os.path.join(prepared, shard), cut)
    assert str(exc.value) == f"{url}: ended after {cut} of its {len(data)} bytes, inside member {member} (truncated)"
    _assert_nothing_final(cache, shard)


def test_a_dropped_connection_is_an_error(prepared, server, cache):
    shard = _manifest(prepared)["shards"][0]["name"]
    data = _bytes(os.path.join(prepared, shard))
    url = _served_with(server, shard, data[:len(data) // 2], length=len(data))  # the server goes away midway
    with pytest.raises(DatasetError) as exc:
        local_folder(server.url)
    assert str(exc.value).startswith(f"{url}: download failed (") and "\n" not in str(exc.value)
    _assert_nothing_final(cache, shard)


def test_a_longer_file_is_refused_at_the_manifest_size(prepared, server, cache):
    shard = _manifest(prepared)["shards"][0]["name"]
    data = _bytes(os.path.join(prepared, shard))
    url = _served_with(server, shard, data + bytes(1024))
    with pytest.raises(DatasetError) as exc:
        local_folder(server.url)
    assert str(exc.value) == f"{url}: more than the {len(data)} bytes the manifest gives (not this dataset's file)"
    _assert_nothing_final(cache, shard)


def test_a_manifest_edited_after_sealing_is_refused_before_anything_is_cached(prepared, server, cache):
    manifest = _manifest(prepared)
    manifest["samples"][0]["mismatch_s"] += 1.0  # a change its manifest_sha256 does not cover
    url = _served_with(server, "manifest.json", json.dumps(manifest).encode())
    with pytest.raises(DatasetError) as exc:
        local_folder(server.url)
    assert str(exc.value) == f"{url}: content differs from its manifest_sha256 (edited or corrupted)"
    assert not os.path.exists(cache) and _shard_requests(server) == []


def test_a_cached_shard_damaged_on_disk_is_fetched_again_under_verify(prepared, server, cache):
    folder = local_folder(server.url)
    shard = _manifest(prepared)["shards"][2]["name"]
    path = os.path.join(folder, shard)
    damaged = bytearray(_bytes(path))
    damaged[len(damaged) // 3] ^= 0xFF
    with open(path, "wb") as f:
        f.write(damaged)
    server.requests.clear()
    local_folder(server.url)  # sizes only: the damage goes unseen, nothing is fetched
    assert _shard_requests(server) == []
    local_folder(server.url, verify=True)
    assert {os.path.basename(p) for _, p in _shard_requests(server)} == {shard}
    assert _bytes(path) == _bytes(os.path.join(prepared, shard))


def test_a_missing_dataset_and_unknown_protocols_are_one_line(server, cache):
    with pytest.raises(DatasetError) as exc:
        local_folder(server.url + "-nowhere")
    assert str(exc.value) == f"{server.url}-nowhere/manifest.json: not found (its server answered 404 File not found)"
    with pytest.raises(DatasetError, match=r"^nosuch://bucket/ds: Protocol not known: nosuch$"):
        local_folder("nosuch://bucket/ds")
    if importlib.util.find_spec("s3fs") is None:  # with s3fs installed this would go to the network
        with pytest.raises(DatasetError, match=r"^s3://bucket/ds: s3:// cannot be read here \(.*\): pip install s3fs$"):
            local_folder("s3://bucket/ds")


def test_file_urls_stream_through_the_same_checks(prepared, cache):
    folder = local_folder("file://" + os.path.abspath(prepared))
    manifest = _manifest(prepared)
    assert folder == os.path.join(cache, manifest["manifest_sha256"])
    shard = manifest["shards"][0]["name"]
    assert _bytes(os.path.join(folder, shard)) == _bytes(os.path.join(prepared, shard))
    assert np.array_equal(PreparedDataset(folder)[0].vertices, PreparedDataset(prepared)[0].vertices)


README_URL = "https://example.org/biwi-prepared/"  # the README's example address, served here by the loopback server


def test_the_readme_example_runs_against_a_loopback_server(prepared, server, cache):
    code = readme_python("Datasets over HTTP or S3")
    assert README_URL in code
    ns: dict = {}
    exec(compile(code.replace(README_URL, server.url + "/"), "README.md (Datasets over HTTP or S3)", "exec"), ns)
    folder = os.path.join(cache, _manifest(prepared)["manifest_sha256"])
    assert ns["ds"].folder == ns["folder"] == ns["again"] == folder
    assert ns["ds"].keys() == PreparedDataset(prepared).keys()


def test_opens_at_once_fetch_each_shard_once_and_clear_a_dead_opens_leftovers(prepared, server, cache):
    manifest = _manifest(prepared)
    folder = os.path.join(cache, manifest["manifest_sha256"])
    os.makedirs(folder)
    leftover = os.path.join(folder, f".{manifest['shards'][0]['name']}.99999999.partial")  # an open that died
    with open(leftover, "wb") as f:
        f.write(b"half a shard")
    results: list[str] = []
    threads = [threading.Thread(target=lambda: results.append(local_folder(server.url))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [folder, folder] and not os.path.exists(leftover)
    gets = sorted(os.path.basename(p) for method, p in _shard_requests(server) if method == "GET")
    assert gets == sorted(sh["name"] for sh in manifest["shards"])  # the second open waited for the first


def test_validate_takes_a_url_and_checks_the_verified_cache(prepared, server, cache, capsys):
    from fxh_cli.data import main as data_main

    assert data_main(["validate", server.url, "--quiet", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["checked"]["samples"] == len(_manifest(prepared)["samples"])
    shard = os.path.join(local_folder(server.url), _manifest(prepared)["shards"][0]["name"])
    with open(shard, "r+b") as f:  # the cache damaged on disk: validate fetches the shard again
        f.seek(700)
        byte = f.read(1)
        f.seek(700)
        f.write(bytes([byte[0] ^ 1]))
    assert data_main(["validate", server.url, "--quiet"]) == 0
    assert _bytes(shard) == _bytes(os.path.join(prepared, os.path.basename(shard)))
    capsys.readouterr()
    assert data_main(["validate", server.url + "/nowhere", "--quiet"]) == 2  # one line, not a traceback
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nowhere" in err


def test_a_query_goes_after_each_files_name(prepared, server, cache):
    folder = local_folder(server.url + "/?token=abc")
    paths = [path for _, path in server.requests]
    assert paths and all(p.endswith("?token=abc") and "/?token" not in p for p in paths), paths
    assert _bytes(os.path.join(folder, "manifest.json")) == _bytes(os.path.join(prepared, "manifest.json"))


def test_a_server_that_cannot_be_reached_is_one_line(cache):
    with pytest.raises(DatasetError) as exc:
        local_folder("http://127.0.0.1:1/ds")
    line = str(exc.value)
    assert line.startswith("http://127.0.0.1:1/ds/manifest.json: its server cannot be reached (Cannot connect to host "
                           "127.0.0.1:1") and "\n" not in line


# A scheme, and the package that brings its fsspec backend (each project's install instructions).
BACKENDS = [("s3", "s3fs"), ("s3a", "s3fs"), ("gs", "gcsfs"), ("gcs", "gcsfs"), ("az", "adlfs"), ("abfs", "adlfs"),
            ("oci", "ocifs"), ("oss", "ossfs")]


@pytest.mark.parametrize("scheme, package", BACKENDS)
def test_a_missing_object_store_backend_names_its_own_package(cache, scheme, package):
    """The backend is not installed here, so the file system fails to import before any connection."""
    if importlib.util.find_spec(package) is not None:
        pytest.skip(f"{package} is installed: opening {scheme}:// would go to the network")
    from fsspec.registry import known_implementations

    why = known_implementations[scheme]["err"]  # what fsspec's ImportError says
    with pytest.raises(DatasetError) as exc:
        local_folder(f"{scheme}://bucket/ds")
    assert str(exc.value) == f"{scheme}://bucket/ds: {scheme}:// cannot be read here ({why}): pip install {package}"
    assert not os.path.exists(cache)


def test_a_missing_dependency_of_fsspecs_own_file_systems_is_named_by_fsspec(cache):
    if importlib.util.find_spec("paramiko") is not None:
        pytest.skip("paramiko is installed: opening sftp:// would connect")
    from fsspec.registry import known_implementations

    why = known_implementations["sftp"]["err"]
    with pytest.raises(DatasetError) as exc:
        local_folder("sftp://host/ds")
    # fsspec's message, and no pip hint of fxh's: the remote extra does not bring paramiko
    assert "paramiko" in why and str(exc.value) == f"sftp://host/ds: sftp:// cannot be read here ({why})"


# Hostile servers: raw sockets on 127.0.0.1, each connection answered by a function of (path, socket,
# stop event) in a thread of its own. What would hang the code before timeouts runs in a subprocess
# with a timeout of its own (HANG_S): a hang is a failure, not a stuck suite.
HANG_S = 60  # seconds a subprocess may take before the test calls it hung
SHORT_S = 1  # --timeout of the tests: a hostile server is given up on in about a second
DRIP_S = 0.05  # seconds between a drip-feeding server's bytes
BIG_MANIFEST = 255 << 20  # bytes: the manifest, under the old limit of 256 MiB
PEAK_RSS_KIB = 300 << 10  # the most a client refusing it may take


@pytest.fixture
def hostile():
    """``hostile(respond)``: the base URL of a server that answers each request with ``respond``."""
    sockets, stop = [], threading.Event()

    def serve(conn, respond):
        with conn:
            request = b""
            while b"\r\n\r\n" not in request and len(request) < 1 << 16:
                data = conn.recv(4096)
                if not data:
                    return
                request += data
            try:
                respond(request.split(b" ")[1].decode(), conn, stop)
            except OSError:  # the client gave up
                pass

    def accept(listener, respond):
        while not stop.is_set():
            try:
                conn, _ = listener.accept()
            except OSError:  # closed at teardown
                return
            threading.Thread(target=serve, args=(conn, respond), daemon=True).start()

    def start(respond) -> str:
        listener = socket.create_server(("127.0.0.1", 0))
        sockets.append(listener)
        threading.Thread(target=accept, args=(listener, respond), daemon=True).start()
        return f"http://127.0.0.1:{listener.getsockname()[1]}/{DATASET}"

    yield start
    stop.set()
    for listener in sockets:
        listener.close()


def _silent(path, conn, stop) -> None:
    stop.wait()  # the request was read; no answer, ever


def _header_drip(path, conn, stop) -> None:
    conn.sendall(b"HTTP/1.1 200 OK\r\nX-Slow: ")  # a header line that never ends, a byte at a time
    while not stop.wait(DRIP_S):
        conn.sendall(b"x")


def _body_drip(path, conn, stop) -> None:
    conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Length: 1000000\r\n\r\n")
    while not stop.wait(DRIP_S):
        conn.sendall(b"{")


def _answer(status: str, headers: dict[str, str], body: bytes = b""):
    def respond(path, conn, stop) -> None:
        lines = "".join(f"{k}: {v}\r\n" for k, v in {**headers, "Content-Length": str(len(body))}.items())
        conn.sendall(f"HTTP/1.1 {status}\r\n{lines}\r\n".encode() + body)

    return respond


def _cli(args: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=HANG_S, env={**os.environ, **(env or {})})


SILENT = f"no answer from its server for {SHORT_S:g} s (--timeout SECONDS or {TIMEOUT_ENV} waits longer)"


@pytest.mark.parametrize("respond", [_silent, _header_drip], ids=["accepts and never answers", "drips its headers"])
def test_a_server_that_never_answers_is_given_up_on_in_one_line(hostile, cache, respond):
    url = hostile(respond)
    start = time.monotonic()
    done = _cli(["fxh-data", "validate", url, "--timeout", str(SHORT_S)])
    assert time.monotonic() - start < 15  # the interpreter's start, and a second of waiting
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr.splitlines()[-1] == f"fxh-data validate: error: {url}/manifest.json: {SILENT}"


def test_fxh_train_gives_up_by_its_flag_and_validate_by_the_environment(hostile, cache, tmp_path):
    url = hostile(_silent)
    done = _cli(["fxh-train", url, "-o", str(tmp_path / "run"), "--encoder", "tiny", "--quiet", "--timeout",
                 str(SHORT_S)])
    assert (done.returncode, done.stderr) == (2, f"fxh-train: error: {url}/manifest.json: {SILENT}\n")
    done = _cli(["fxh-data", "validate", url, "--quiet"], env={TIMEOUT_ENV: str(SHORT_S)})
    assert (done.returncode, done.stderr) == (2, f"fxh-data validate: error: {url}/manifest.json: {SILENT}\n")
    done = _cli(["fxh-data", "validate", url, "--quiet"], env={TIMEOUT_ENV: "soon"})
    assert (done.returncode, done.stderr) == (
        2, f"fxh-data validate: error: {TIMEOUT_ENV}='soon': not a number of seconds above 0 and at most 86400\n")


def test_a_line_says_how_long_a_silent_server_has_been_waited_for(hostile, cache):
    url = hostile(_silent)
    done = _cli(["fxh-data", "validate", url, "--timeout", "2.5"])  # stderr is a pipe: log lines, no bar frames
    first, last, error = done.stderr.splitlines()  # on opening (after a second), on closing (before 2.5 s)
    assert re.fullmatch(rf"{re.escape(url)}/manifest.json: no answer yet, [12] s \(given up at 2.5 s\)", first)
    assert last == f"{url}/manifest.json: no answer yet, 2 s (given up at 2.5 s)"
    assert error == (f"fxh-data validate: error: {url}/manifest.json: no answer from its server for 2.5 s "
                     f"(--timeout SECONDS or {TIMEOUT_ENV} waits longer)")


def test_a_server_dripping_a_byte_at_a_time_is_given_up_on_by_the_minimum_rate(hostile, cache):
    url = hostile(_body_drip)
    start = time.monotonic()
    done = _cli(["fxh-data", "validate", url, "--quiet", "--timeout", str(SHORT_S)])
    assert time.monotonic() - start < 15
    assert (done.returncode, done.stderr) == (
        2, f"fxh-data validate: error: {url}/manifest.json: under {MIN_RATE} bytes a second for {SHORT_S:g} s, the "
           f"least fxh waits on: given up (--timeout SECONDS or {TIMEOUT_ENV} widens the window)\n")


# The client's own peak (VmHWM: its memory's high-water mark since exec; ru_maxrss would count the
# forking parent's too), in bytes.
RSS_PROBE = """
import sys
from fxh_data.errors import DatasetError
from fxh_data.dataset.remote import local_folder
try:
    local_folder(sys.argv[1])
except DatasetError as exc:
    print(exc)
""" + PRINT_PEAK_KIB


def _big_manifest(path, conn, stop) -> None:
    """A 255 MiB JSON document, generated as it is sent (never whole in this process)."""
    head, tail, block = b'{"samples": "', b'"}', b"a" * (1 << 20)
    conn.sendall(f"HTTP/1.1 200 OK\r\nContent-Length: {BIG_MANIFEST}\r\n\r\n".encode() + head)
    left = BIG_MANIFEST - len(head) - len(tail)
    while left and not stop.is_set():
        conn.sendall(block[:left])
        left -= min(left, len(block))
    conn.sendall(tail)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/self/status is Linux's")
def test_a_255_mib_manifest_is_refused_before_parsing_in_under_300_mib(hostile, cache):
    url = hostile(_big_manifest)
    done = subprocess.run([sys.executable, "-c", RSS_PROBE, url], capture_output=True, text=True, timeout=HANG_S)
    line, peak = done.stdout.splitlines()
    assert line == f"{url}/manifest.json: more than {MANIFEST_LIMIT} bytes; not a manifest of fxh-data prepare"
    assert int(peak) < PEAK_RSS_KIB, f"peak RSS {int(peak) / 2**10:.0f} MiB"


DEEP = 100_000  # levels of '[': far past json's recursion limit
TOO_DEEP = f"nested {DEEP} levels deep (a manifest nests at most {MAX_NESTING}); not a manifest of fxh-data prepare"


def test_a_deeply_nested_manifest_is_refused_before_parsing_remote_and_local(hostile, cache, prepared_copy):
    url = hostile(_answer("200 OK", {}, b"[" * DEEP + b"]" * DEEP))
    with pytest.raises(DatasetError) as exc:
        local_folder(url)
    assert str(exc.value) == f"{url}/manifest.json: {TOO_DEEP}"
    path = os.path.join(prepared_copy, "manifest.json")
    with open(path, "wb") as f:
        f.write(b"[" * DEEP)  # not even closed: refused for its depth, not left to json's recursion
    with pytest.raises(DatasetError) as exc:
        load_manifest(prepared_copy)
    assert str(exc.value) == f"{path}: {TOO_DEEP}"
    assert validate(prepared_copy, 1).errors == [f"{path}: {TOO_DEEP}"]


def test_the_manifest_may_nest_as_deep_as_the_limit_and_its_strings_hold_any_brackets(prepared_copy):
    path = os.path.join(prepared_copy, "manifest.json")
    manifest = _manifest(prepared_copy)
    deepest = {"tool": {**manifest["tool"], "x": "[[[{{{" * DEEP}}  # brackets in a string do not nest
    nested = json.dumps([[]])
    for _ in range(MAX_NESTING - 4):  # tool (2), x (3), then arrays to the limit
        nested = f"[{nested}]"
    for value, ok in ((deepest["tool"]["x"], True), (json.loads(nested), True), ([json.loads(nested)], False)):
        with open(path, "w") as f:
            json.dump({**manifest, "tool": {**manifest["tool"], "x": value}}, f)
        if ok:
            assert load_manifest(prepared_copy, check_schema=False).tool["x"] == value
        else:
            with pytest.raises(DatasetError, match=rf"nested {MAX_NESTING + 1} levels deep"):
                load_manifest(prepared_copy, check_schema=False)


def test_a_local_manifest_that_is_a_fifo_is_refused_unopened(prepared_copy):
    path = os.path.join(prepared_copy, "manifest.json")
    os.remove(path)
    os.mkfifo(path)
    result: list = []

    def load() -> None:
        try:
            load_manifest(prepared_copy)
        except DatasetError as exc:
            result.append(str(exc))

    t = threading.Thread(target=load, daemon=True)  # before the fix, open() blocks here for a writer
    t.start()
    t.join(HANG_S)
    assert result == [f"{path}: fifo, not read"]


@pytest.mark.parametrize("where, line", [
    ("file:///etc/passwd", "redirected to file:///etc/passwd: refused, only http(s) redirects are followed"),
    ("ftp://127.0.0.1/x", "redirected to ftp://127.0.0.1/x: refused, only http(s) redirects are followed"),
    ("/ds/manifest.json", "redirect loop at {url}/manifest.json"),
    ("/elsewhere", "redirect loop at {base}/elsewhere"),
])
def test_a_redirect_to_another_scheme_or_in_a_loop_has_its_own_line(hostile, cache, where, line):
    url = hostile(_answer("302 Found", {"Location": where}))
    with pytest.raises(DatasetError) as exc:
        local_folder(url)
    base = url.rsplit("/", 1)[0]
    assert str(exc.value) == f"{url}/manifest.json: " + line.format(url=url, base=base)


def test_more_redirects_than_the_limit_are_refused(hostile, cache):
    def onward(path, conn, stop) -> None:
        n = int(path.rsplit("/", 1)[1]) + 1 if path.startswith("/hop/") else 0
        _answer("307 Temporary Redirect", {"Location": f"/hop/{n}"})(path, conn, stop)

    url = hostile(onward)
    with pytest.raises(DatasetError) as exc:
        local_folder(url)
    assert str(exc.value) == f"{url}/manifest.json: more than {MAX_REDIRECTS} redirects"


def test_a_served_dataset_is_read_through_redirects(prepared, server, hostile, cache):
    url = hostile(lambda path, conn, stop: _answer("301 Moved Permanently", {
        "Location": server.url + path[len(f"/{DATASET}"):]})(path, conn, stop))
    assert local_folder(url) == os.path.join(cache, _manifest(prepared)["manifest_sha256"])


def test_a_compressed_answer_is_refused_not_inflated(hostile, cache):
    bomb = gzip.compress(bytes(64 << 20), 9)  # 64 KiB on the wire, 64 MiB inflated
    url = hostile(_answer("200 OK", {"Content-Encoding": "gzip"}, bomb))
    with pytest.raises(DatasetError) as exc:
        local_folder(url)
    assert str(exc.value) == (f"{url}/manifest.json: sent gzip-encoded (Content-Encoding), though asked for as "
                              "stored; serve the files without a Content-Encoding")


def test_an_answer_that_is_not_http_is_one_line(hostile, cache):
    url = hostile(lambda path, conn, stop: conn.sendall(b"HTTP/1.1 200 OK\r\nX-Big: " + b"a" * 100_000 + b"\r\n\r\n"))
    with pytest.raises(DatasetError) as exc:
        local_folder(url)
    line = str(exc.value)
    assert line.startswith(f"{url}/manifest.json: its server's answer is not valid HTTP (Got more than 8190 bytes")
    assert "\n" not in line and len(line) < len(url) + 300
