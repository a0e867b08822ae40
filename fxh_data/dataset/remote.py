"""Prepared datasets at a URL: streamed once into a local cache, verified on the way in.

A dataset folder published on a web server or in object storage (``https://host/biwi/``,
``s3://bucket/biwi``, any protocol fsspec knows) is read through fsspec:

1. ``manifest.json``: checked against its schema and its own ``manifest_sha256``, as ``validate``
   does; its checksum names the cache folder, ``$FXH_CACHE/<manifest_sha256>/`` (default
   ``~/.cache/fxh/``).
2. ``templates.npz`` and every shard: streamed once, hashed as the bytes arrive, never more bytes
   than the manifest gives. A shard's tar headers are parsed as they stream by: each member must be
   the one the manifest records at that offset with that size, and its sha256 is checked the moment
   its last byte passes. Bytes go to a temporary name in the cache, renamed to the final name only
   once the whole file's size and sha256 match, so a final name in the cache only ever holds
   verified bytes.
3. ``manifest.json`` last. A second open fetches only the manifest and finds the files in the cache
   (sizes checked; ``verify=True`` hashes them again and fetches any that fail).

>>> folder = local_folder("https://example.org/biwi/", progress=True)   # a local folder, verified
>>> PreparedDataset("https://example.org/biwi/")                         # the same, through the reader

A server is given ``timeout`` seconds (``--timeout``, else ``$FXH_REMOTE_TIMEOUT``, else 60) to
answer each request and each read: one silent that long, or a file arriving slower than
``MIN_RATE`` bytes a second over that long (a drip-feed), is given up on in one line; while a
server is silent, a line says for how long (``progress``). http(s) is read with fsspec's aiohttp
session: redirects are followed to http(s) only, ``MAX_REDIRECTS`` at most, and files are asked
for as stored (no Content-Encoding). ``s3://`` passes the timeout to botocore; other protocols'
single reads keep their backend's own timeouts, the minimum rate applies to them all.

Needs the ``remote`` extra (fsspec and aiohttp: ``pip install 'fxh[remote]'``); object stores
also need their fsspec backend (``s3://``: s3fs, ``gs://``: gcsfs, ``az://``: adlfs, …), which the
error names when it is missing. Every fault is a ``DatasetError`` of one line naming the URL (and
the member).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hashlib
import math
import os
import re
import time
from collections.abc import Callable, Coroutine, Iterable, Iterator
from dataclasses import dataclass

from fxh_data.dataset.manifest import (
    CHECKSUM_FIELD,
    MANIFEST,
    MANIFEST_LIMIT,
    manifest_checksum,
    manifest_record,
    parse_json,
    schema_errors,
)
from fxh_data.dataset.records import Manifest
from fxh_data.dataset.shards import TarCheck, TarMember
from fxh_data.errors import DatasetError
from fxh_data.io.atomic import replacing, write_bytes
from fxh_data.progress import LIVE_INTERVAL_S, bar

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; concurrent opens then each fetch what is missing
    fcntl = None

CACHE_ENV = "FXH_CACHE"  # the cache's root, where set
DEFAULT_CACHE = os.path.join("~", ".cache", "fxh")
CHUNK = 1 << 20  # bytes asked of the stream at a time
TIMEOUT_ENV = "FXH_REMOTE_TIMEOUT"  # seconds a server may stay silent, where set
DEFAULT_TIMEOUT_S = 60.0
MAX_TIMEOUT_S = 86400.0  # a day: a longer wait is a typo, not a server
MIN_RATE = 1024  # bytes/s: a file slower than this over a whole timeout's window is given up on (a drip-feed)
MAX_REDIRECTS = 10  # as browsers and aiohttp
MESSAGE_CHARS = 200  # of a parser's message, which quotes what it read
WAIT_NOTICE_S = 1.0  # seconds of silence before a line says the server is being waited for
_HTTP = ("http", "https")
_REDIRECTS = (301, 302, 303, 307, 308)
_NOT_FOUND = (404, 410)
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
_PARTIAL = ".partial"  # how fxh_data.io.atomic.temporary_name ends


@dataclass(frozen=True)
class RemoteFile:
    """A file of the dataset to fetch: ``name`` in the folder, ``size`` (bytes), ``sha256`` (hex);
    ``members`` by name for a shard, None for the templates."""

    name: str
    size: int
    sha256: str
    members: dict[str, TarMember] | None = None


def is_url(dataset: str) -> bool:
    """Whether ``dataset`` is a URL (``scheme://…``, ``file://`` included) rather than a path."""
    return bool(_URL.match(dataset))


def cache_root(cache: str | None = None) -> str:
    """Where cached datasets go: ``cache``, else ``$FXH_CACHE``, else ``~/.cache/fxh``."""
    return os.path.expanduser(cache or os.environ.get(CACHE_ENV) or DEFAULT_CACHE)


def remote_timeout(timeout: float | None = None) -> float:
    """Seconds a server may stay silent: ``timeout``, else ``$FXH_REMOTE_TIMEOUT``, else
    ``DEFAULT_TIMEOUT_S``; DatasetError (one line) for one that is not a number of seconds above 0
    and at most ``MAX_TIMEOUT_S``."""
    where, value = "timeout", timeout
    if timeout is None:
        text = os.environ.get(TIMEOUT_ENV, "").strip()
        if not text:
            return DEFAULT_TIMEOUT_S
        where = f"{TIMEOUT_ENV}={text!r}"
        try:
            value = float(text)
        except ValueError:
            value = math.nan
    if not 0 < value <= MAX_TIMEOUT_S:  # NaN too
        raise DatasetError(f"{where}: not a number of seconds above 0 and at most {MAX_TIMEOUT_S:g}")
    return value


def local_folder(dataset: str, cache: str | None = None, progress: bool = False, verify: bool = False,
                 timeout: float | None = None) -> str:
    """A local folder holding ``dataset``: a path is returned unchanged; a URL is fetched into
    ``cache_root(cache)/<manifest_sha256>/`` (what is missing there, each file verified as it
    streams; ``verify``: files already cached are hashed again, and fetched again if they fail) and
    that folder is returned. ``progress``: a bar of bytes fetched on stderr, and a line while a
    server is silent. ``timeout``: seconds (``remote_timeout``) a server may stay silent, and the
    window of the minimum rate. DatasetError (one line naming the URL, and the member) for a
    fault; nothing unverified is left under a final name."""
    if not is_url(dataset):
        return dataset
    base = dataset.rstrip("/")
    if base.endswith("/" + MANIFEST):  # the manifest's own URL names its folder too
        base = base[: -len(MANIFEST) - 1]
    source = _Source(base, remote_timeout(timeout), progress)
    raw, manifest = source.manifest()
    folder = os.path.join(cache_root(cache), manifest.manifest_sha256)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{folder}: cannot make the cache folder ({exc.strerror or exc}); set {CACHE_ENV}") from None
    with _Lock(folder):
        wanted = [f for f in remote_files(manifest) if not _cached(os.path.join(folder, f.name), f, verify)]
        with bar(total=sum(f.size for f in wanted), unit="B", unit_scale=True, unit_divisor=1024,
                 desc="download", disable=not (progress and wanted)) as b:
            for f in wanted:
                source.fetch(f, os.path.join(folder, f.name), b.update)
        path = os.path.join(folder, MANIFEST)
        if not os.path.isfile(path) or _read(path) != raw:
            write_bytes(path, raw)  # last: a cache folder with a manifest has had every file verified
    return folder


class _Source:
    """The dataset's folder at a URL, read through fsspec; ``timeout``: seconds a server may stay
    silent; ``progress``: a line on stderr while it is."""

    def __init__(self, base: str, timeout: float, progress: bool) -> None:
        # a query (an access token: ?token=…) belongs after each file's name, not after the folder's
        base, _, query = base.partition("?")
        self.base, self.query = base.rstrip("/"), f"?{query}" if query else ""
        self.protocol = base.split("://", 1)[0].lower()
        self.timeout, self.progress = timeout, progress
        try:
            import fsspec
        except ImportError:
            raise DatasetError(f"{base}: reading a dataset at a URL needs fsspec: pip install 'fxh[remote]'") from None
        try:
            self.fs, self.root = fsspec.core.url_to_fs(base, **_storage_options(self.protocol, timeout))
        except ImportError as exc:  # the protocol's own package is missing; fsspec's message says which
            line = f"{base}: {self.protocol}:// cannot be read here ({exc}){_install_hint(self.protocol)}"
            raise DatasetError(line) from None
        except ValueError as exc:  # fsspec: "Protocol not known"
            raise DatasetError(f"{base}: {exc}") from None
        except OSError as exc:  # a file system that connects when it is made (ftp, sftp, …)
            raise DatasetError(f"{base}: cannot connect ({exc.strerror or exc})") from None
        self.root = self.root.rstrip("/")

    def url(self, name: str) -> str:
        return f"{self.base}/{name}{self.query}"

    def chunks(self, name: str, most: int) -> Iterator[bytes]:
        """The file's bytes as they arrive, in chunks of at most ``CHUNK``, no more than ``most``
        in all; DatasetError (one line naming the URL) when the server is silent for
        ``timeout`` seconds, slower than ``MIN_RATE`` over that long, or the read fails."""
        url = self.url(name)
        pace = _Pace(url, self.timeout)
        stream = self._http(url, most) if self.protocol in _HTTP else self._fsspec(name, most)
        try:
            with contextlib.closing(stream):
                for chunk in stream:
                    pace.passed(len(chunk))
                    yield chunk
        except DatasetError:
            raise
        except FileNotFoundError:  # fsspec's protocols but http(s), which say so as their status
            raise DatasetError(f"{url}: not found") from None
        except TimeoutError:  # aiohttp's own timeouts (connect, read), where they come first
            raise DatasetError(_silent(url, self.timeout)) from None
        except Exception as exc:  # fsspec and its backends (aiohttp, botocore, …) raise many types
            line = _http_fault(url, exc) if self.protocol in _HTTP else None
            raise DatasetError(line or f"{url}: download failed ({type(exc).__name__}: {_one_line(exc)})") from None

    def _fsspec(self, name: str, most: int) -> Iterator[bytes]:
        with self.fs.open(f"{self.root}/{name}{self.query}", "rb") as f:
            got = 0
            while got < most and (chunk := f.read(min(CHUNK, most - got))):
                got += len(chunk)
                yield chunk

    def _http(self, url: str, most: int) -> Iterator[bytes]:
        """One streamed GET on fsspec's aiohttp session, redirects followed here (http(s) only,
        no loop, ``MAX_REDIRECTS`` at most), each step awaited for ``timeout`` seconds."""
        from fsspec.asyn import sync

        session = sync(self.fs.loop, self.fs.set_session)
        seen: list[str] = []
        at = url
        while True:
            response = self._wait(url, _get(session, self.fs.encode_url(at)))
            if response.status not in _REDIRECTS or "Location" not in response.headers:
                break
            self.fs.loop.call_soon_threadsafe(response.close)
            location = response.headers["Location"]
            try:
                to = response.url.join(self.fs.encode_url(location))
            except ValueError:
                raise DatasetError(f"{url}: redirected to {location!r}, which is not a URL") from None
            seen.append(at)
            at = str(to)
            if to.scheme not in _HTTP:
                raise DatasetError(f"{url}: redirected to {at}: refused, only http(s) redirects are followed")
            if at in seen:
                raise DatasetError(f"{url}: redirect loop at {at}")
            if len(seen) > MAX_REDIRECTS:
                raise DatasetError(f"{url}: more than {MAX_REDIRECTS} redirects")
        try:
            if response.status in _NOT_FOUND:
                raise DatasetError(f"{url}: not found (its server answered {response.status} {response.reason})")
            if not 200 <= response.status < 300:
                raise DatasetError(f"{url}: its server answered {response.status} {response.reason}")
            encoding = response.headers.get("Content-Encoding", "identity").strip().lower()
            if encoding != "identity":  # asked for as stored: the checksums are of the bytes as stored
                raise DatasetError(f"{url}: sent {encoding}-encoded (Content-Encoding), though asked for as "
                                   "stored; serve the files without a Content-Encoding")
            got = 0
            while got < most and (chunk := self._wait(url, response.content.read(min(CHUNK, most - got)))):
                got += len(chunk)
                yield chunk
        finally:
            self.fs.loop.call_soon_threadsafe(response.close)

    def _wait(self, url: str, step: Coroutine):
        """``step``'s result, run on fsspec's event loop: given up on (cancelled) after
        ``timeout`` seconds, with a line on stderr (``progress``) once it has taken
        ``WAIT_NOTICE_S``."""
        future = asyncio.run_coroutine_threadsafe(step, self.fs.loop)
        start = time.monotonic()
        notice = None
        try:
            while not concurrent.futures.wait([future], timeout=LIVE_INTERVAL_S).done:
                waited = time.monotonic() - start
                if waited >= self.timeout:
                    raise DatasetError(_silent(url, self.timeout))
                if self.progress and waited >= WAIT_NOTICE_S:
                    if notice is None:
                        notice = bar(total=self.timeout, initial=waited, desc=f"{url}: no answer yet", unit="s",
                                     bar_format="{desc}, {n:.0f} s (given up at {total:g} s)")
                    else:
                        notice.update(waited - notice.n)
            return future.result()
        finally:
            future.cancel()  # nothing once it is done; else the request is aborted on the loop
            if notice is not None:
                notice.close()

    def manifest(self) -> tuple[bytes, Manifest]:
        """The manifest's bytes and content, once its schema and its own checksum pass (never
        more than ``MANIFEST_LIMIT`` + 1 bytes read)."""
        url = self.url(MANIFEST)
        raw = bytearray()
        with contextlib.closing(self.chunks(MANIFEST, MANIFEST_LIMIT + 1)) as chunks:
            for chunk in chunks:
                raw += chunk
        doc = parse_json(raw, url)
        errors = schema_errors(doc)
        if errors:  # the schema also pins the file names (no path leads out of the cache folder)
            raise DatasetError(f"{url}: does not match the manifest schema: {errors[0]}")
        if manifest_checksum(doc) != doc[CHECKSUM_FIELD]:
            raise DatasetError(f"{url}: content differs from its {CHECKSUM_FIELD} (edited or corrupted)")
        return bytes(raw), manifest_record(doc, url, check_schema=False)

    def fetch(self, f: RemoteFile, path: str, progress: Callable[[int], object]) -> None:
        """Stream ``f`` into ``path``: under a temporary name, renamed once verified."""
        try:
            with (replacing(path) as tmp, open(tmp, "wb") as out,
                  contextlib.closing(self.chunks(f.name, f.size + 1)) as chunks):
                receive(chunks, f, self.url(f.name), out.write, progress)
                out.flush()
                os.fsync(out.fileno())
        except OSError as exc:
            raise DatasetError(f"{path}: cannot write to the cache ({exc.strerror or exc})") from None


class _Pace:
    """The minimum rate: over each window of ``timeout`` seconds a file must bring at least
    ``MIN_RATE`` bytes a second, or it is given up on (a server dripping a byte at a time never
    stays silent long enough for a read's timeout)."""

    def __init__(self, url: str, timeout: float) -> None:
        self.url, self.timeout = url, timeout
        self.start: float | None = None  # the window's start (the first chunk's arrival: the wait for it is bounded)
        self.got = 0  # bytes since

    def passed(self, n: int) -> None:
        now = time.monotonic()
        if self.start is None:
            self.start = now
        self.got += n
        if now - self.start < self.timeout:
            return
        if self.got < MIN_RATE * (now - self.start):
            raise DatasetError(f"{self.url}: under {MIN_RATE} bytes a second for {self.timeout:g} s, the least fxh "
                               f"waits on: given up ({_LONGER} widens the window)")
        self.start, self.got = now, 0


_LONGER = f"--timeout SECONDS or {TIMEOUT_ENV}"


def _silent(url: str, timeout: float) -> str:
    return f"{url}: no answer from its server for {timeout:g} s ({_LONGER} waits longer)"


async def _get(session, url):
    """A GET of the file as stored (no Content-Encoding), redirects not followed."""
    return await session.get(url, allow_redirects=False, headers={"Accept-Encoding": "identity"})


def _storage_options(protocol: str, timeout: float) -> dict:
    """fsspec's options for ``protocol`` that bound each connect and read by ``timeout``
    seconds: aiohttp's for http(s) (and no overall limit: aiohttp's default gives up on any
    response after 5 minutes, a large shard's download included), botocore's for s3."""
    if protocol in _HTTP:
        import aiohttp

        limits = aiohttp.ClientTimeout(total=None, connect=None, sock_connect=timeout, sock_read=timeout)
        return {"client_kwargs": {"timeout": limits, "auto_decompress": False}}
    if protocol in ("s3", "s3a"):
        return {"config_kwargs": {"connect_timeout": timeout, "read_timeout": timeout}}
    return {}


def _http_fault(url: str, exc: Exception) -> str | None:
    """The line for an aiohttp failure that has one of its own (None for the rest)."""
    import aiohttp

    if isinstance(exc, aiohttp.ClientConnectorError):  # refused, no route, no such host
        return f"{url}: its server cannot be reached ({_one_line(exc)})"
    if isinstance(exc, aiohttp.ClientResponseError):  # its parser's (statuses are checked here, not raised)
        return f"{url}: its server's answer is not valid HTTP ({_one_line(exc.message)[:MESSAGE_CHARS]})"
    return None


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def _install_hint(protocol: str) -> str:
    """": pip install …" for a protocol whose fsspec backend failed to import: fxh's remote extra
    for http(s) (aiohttp); for a backend outside fsspec, its package, as fsspec's registry gives
    its class (``gcsfs.GCSFileSystem`` for gs://; pip reads ``_`` and ``-`` alike in a name).
    Empty for fsspec's own implementations, whose message (its registry's ``err``) names what
    they lack, and for protocols the registry does not know."""
    from fsspec.registry import known_implementations

    if protocol in ("http", "https"):
        return ": pip install 'fxh[remote]'"
    package = known_implementations.get(protocol, {}).get("class", "fsspec.").split(".", 1)[0]
    return "" if package == "fsspec" else f": pip install {package}"


def receive(chunks: Iterable[bytes], f: RemoteFile, url: str, sink: Callable[[bytes], object] | None = None,
            progress: Callable[[int], object] | None = None) -> None:
    """Consume a file's bytes as they arrive, passing each chunk to ``sink`` (and its length to
    ``progress``): no more than ``f.size`` bytes are taken; a shard's members are checked as they
    pass (``TarCheck``); at the end the size and sha256 must be the manifest's. DatasetError (one
    line naming ``url``, and the member) at the first fault."""
    whole = hashlib.sha256()
    check = TarCheck(url, f.members) if f.members is not None else None
    total = 0
    for chunk in chunks:
        total += len(chunk)
        if total > f.size:
            raise DatasetError(f"{url}: more than the {f.size} bytes the manifest gives (not this dataset's file)")
        whole.update(chunk)
        if check is not None:
            check.feed(chunk)
        if sink is not None:
            sink(chunk)
        if progress is not None:
            progress(len(chunk))
    if total < f.size:
        where = check.where() if check is not None else ""
        raise DatasetError(f"{url}: ended after {total} of its {f.size} bytes{where} (truncated)")
    if check is not None:
        check.finish()
    if whole.hexdigest() != f.sha256:
        raise DatasetError(f"{url}: sha256 differs from the manifest (corrupted in storage or on the way)")


def remote_files(manifest: Manifest) -> list[RemoteFile]:
    """The templates and the shards, with what the manifest says of them."""
    members: dict[str, dict[str, TarMember]] = {}
    for s in manifest.samples:
        for suffix, m in s.members.items():
            name = f"{s.key}.{suffix}"
            members.setdefault(s.shard, {})[name] = TarMember(name, m.offset, m.size, m.sha256)
    t = manifest.templates
    shards = [RemoteFile(sh.name, sh.size, sh.sha256, members.get(sh.name, {})) for sh in manifest.shards]
    return [RemoteFile(t.file, t.size, t.sha256), *shards]


def _cached(path: str, f: RemoteFile, verify: bool) -> bool:
    """Whether the cache holds ``f`` (its size; with ``verify``, also re-hashed and its members
    checked, and removed when it fails)."""
    if not os.path.isfile(path) or os.path.getsize(path) != f.size:
        return False
    if verify:
        try:
            receive(_file_chunks(path), f, path)
        except DatasetError:  # changed on this disk since it was verified: fetched again
            os.remove(path)
            return False
    return True


def _file_chunks(path: str) -> Iterator[bytes]:
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            yield chunk


def _read(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


class _Lock:
    """An exclusive ``flock`` on the cache folder while it is filled: opens of the same dataset
    (the ranks of a torchrun on one node) wait for the first, then find its files cached. Once it
    is held, a temporary file in the folder is one an open that died left: it is removed."""

    def __init__(self, folder: str) -> None:
        self.folder = folder
        self.fd: int | None = None

    def __enter__(self) -> _Lock:
        if fcntl is not None:
            self.fd = os.open(self.folder, os.O_RDONLY)
            fcntl.flock(self.fd, fcntl.LOCK_EX)
            for name in os.listdir(self.folder):
                if name.startswith(".") and name.endswith(_PARTIAL):
                    os.remove(os.path.join(self.folder, name))
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            os.close(self.fd)  # releases the lock
            self.fd = None
