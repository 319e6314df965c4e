"""A run directory on object storage: `--out s3://bucket/prefix`, or any URI that pyarrow.fs
resolves (s3://, gs://, hdfs://) or that fsspec knows (through pyarrow's FSSpecHandler).

A run writes a local directory as always, its *staging* copy (`$ES_RAY_STAGING`, by default
~/.cache/es_ray/staging, then the URI's scheme, bucket and prefix), and a `Mirror` uploads
what changed there after each committed generation (in a thread: an upload never holds up
training), and everything at the end. A file that must be local while it is written (a
TensorBoard event file, metrics.jsonl being appended to) is uploaded whole each time it
changed; a command that reads a run (`--resume`, `--fork`, evaluate, plot, compare) first
`pull`s it into its staging copy and reads that.

Object stores have no rename, so a checkpoint is uploaded as its files first and its
manifest.json last: a checkpoint counts only with its manifest, and the manifest names each
file's SHA-256 (es_ray.runs.checkpoint), so one cut off mid-upload is either no checkpoint (no
manifest: `pull` passes over it and says so) or a damaged one (a file that does not match:
the loader skips it for the newest good one). A checkpoint the run prunes is deleted there
too (checkpoint.keep).

Credentials and endpoints come from the standard environment, as boto3 and pyarrow read them:
for S3 `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY` (or a profile, or an instance role),
`AWS_ENDPOINT_URL_S3` or `AWS_ENDPOINT_URL`, `AWS_REGION`. `open_remote` checks the scheme,
the credentials and the bucket before anything is written or Ray starts.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from es_ray.errors import ConfigError

SCHEME = re.compile(r"^([a-zA-Z][a-zA-Z0-9+.-]*)://(.*)$")
MANIFEST = "manifest.json"  # es_ray.runs.checkpoint's: the file that makes a checkpoint count
UPLOADED = ".es_ray_uploaded"  # in a staging copy: everything in it is at its URI too
SYNC_EVERY_S = 30.0  # the longest a finished generation waits for its upload, unless asked sooner
ALLOWED = "s3://BUCKET/PREFIX, gs://BUCKET/PREFIX, another URI pyarrow.fs or fsspec resolves, or a local path"


def is_uri(text) -> bool:
    """Whether `text` names a run directory by URI (scheme://…) rather than a local path."""
    return isinstance(text, str) and SCHEME.match(text) is not None and not text.startswith("file://")


@dataclass(frozen=True)
class RemoteDir:
    """A directory at `uri`: `path` inside the filesystem `fs` (pyarrow.fs)."""

    uri: str
    fs: object
    path: str

    def join(self, *parts: str) -> str:
        return "/".join([self.path.rstrip("/"), *parts])

    def files(self) -> dict[str, int]:
        """Every file below the directory: its path relative to it → its size."""
        from pyarrow import fs as pafs

        selector = pafs.FileSelector(self.path, recursive=True, allow_not_found=True)
        base = self.path.rstrip("/") + "/"
        return {
            info.path[len(base) :]: info.size
            for info in self.fs.get_file_info(selector)
            if info.type == pafs.FileType.File and info.path.startswith(base)
        }

    def upload(self, local: Path, rel: str, upto: int | None = None) -> None:
        """`local` as the object `rel` (its first `upto` bytes where given). One object is
        written whole or not at all: the store shows it only once its upload completed."""
        with open(local, "rb") as src, self.fs.open_output_stream(self.join(rel)) as dst:
            left = upto
            while left is None or left > 0:
                block = src.read(1 << 20 if left is None else min(1 << 20, left))
                if not block:
                    break
                dst.write(block)
                left = None if left is None else left - len(block)

    def download(self, rel: str, local: Path) -> None:
        local.parent.mkdir(parents=True, exist_ok=True)
        with self.fs.open_input_stream(self.join(rel)) as src, open(local, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)

    def read_bytes(self, rel: str) -> bytes:
        with self.fs.open_input_stream(self.join(rel)) as src:
            return src.read()

    def delete(self, rel: str) -> None:
        from pyarrow import fs as pafs

        target = self.join(rel)
        info = self.fs.get_file_info(target)
        if info.type == pafs.FileType.Directory:
            self.fs.delete_dir(target)
        elif info.type == pafs.FileType.File:
            self.fs.delete_file(target)


def _aws_credentials_found() -> bool:
    """Whether the standard chain has AWS credentials: the environment, a profile's files, a
    web identity or container role; else botocore's whole chain (the instance role too) where
    botocore is installed. Without botocore an instance role cannot be ruled out here, so
    pyarrow's own chain is left to find one (True)."""
    env = os.environ
    if env.get("AWS_ACCESS_KEY_ID") and env.get("AWS_SECRET_ACCESS_KEY"):
        return True
    if env.get("AWS_WEB_IDENTITY_TOKEN_FILE") or env.get("AWS_CONTAINER_CREDENTIALS_RELATIVE_URI"):
        return True
    if env.get("AWS_CONTAINER_CREDENTIALS_FULL_URI"):
        return True
    files = [env.get("AWS_SHARED_CREDENTIALS_FILE", "~/.aws/credentials"), env.get("AWS_CONFIG_FILE", "~/.aws/config")]
    if any(Path(f).expanduser().is_file() for f in files):
        return True
    try:
        import botocore.session
    except ImportError:
        return True
    try:
        return botocore.session.Session().get_credentials() is not None
    except Exception:  # a broken profile: no credentials, as far as a run can tell
        return False


def _s3(bucket_path: str):
    from pyarrow import fs as pafs

    # pyarrow's S3FileSystem does not read the endpoint from the environment itself
    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
    region = os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION")
    # allow_delayed_open: an object smaller than one part goes up in one PutObject, not a
    # multipart upload (one request instead of three)
    kwargs = {"allow_delayed_open": True, **({"endpoint_override": endpoint} if endpoint else {})}
    if region or endpoint:
        kwargs["region"] = region or "us-east-1"
    return pafs.S3FileSystem(**kwargs), bucket_path


def _filesystem(uri: str, key: str):
    """(pyarrow filesystem, path inside it) for `uri`, or one ConfigError."""
    from pyarrow import fs as pafs

    scheme, rest = SCHEME.match(uri).groups()
    scheme = scheme.lower()
    if scheme in ("s3", "s3a"):
        if not _aws_credentials_found():
            raise ConfigError(
                key,
                f"{uri!r}: no AWS credentials found",
                "AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, AWS_PROFILE or ~/.aws/credentials, or an instance role",
            )
        return _s3(rest)
    try:
        return pafs.FileSystem.from_uri(uri)
    except (ValueError, OSError, TypeError) as exc:
        arrow_error = exc
    try:
        import fsspec

        fsspec.get_filesystem_class(scheme)
    except (ImportError, ValueError):
        raise ConfigError(key, f"{uri!r}: no filesystem knows the scheme {scheme}://", ALLOWED) from None
    try:
        filesystem, path = fsspec.core.url_to_fs(uri)
    except Exception as exc:  # fsspec's backends raise their own kinds
        raise ConfigError(key, f"{uri!r}: {type(exc).__name__}: {exc} (pyarrow: {arrow_error})", ALLOWED) from None
    return pafs.PyFileSystem(pafs.FSSpecHandler(filesystem)), path


def open_remote(uri: str, key: str = "--out", must_exist: bool = False) -> RemoteDir:
    """The run directory at `uri`, checked: a known scheme, credentials, a bucket (or top
    directory) that exists and answers; with `must_exist`, a run there. One ConfigError
    naming what is wrong otherwise, before anything is written."""
    from pyarrow import fs as pafs

    fs, path = _filesystem(uri, key)
    path = path.strip("/")
    top = path.split("/", 1)[0]
    if not top:
        raise ConfigError(key, f"{uri!r} names no bucket", ALLOWED)
    try:
        info = fs.get_file_info(top)
    except OSError as exc:
        raise ConfigError(key, f"{uri!r}: the store did not answer ({_first_line(exc)})", ALLOWED) from None
    if info.type == pafs.FileType.NotFound:
        raise ConfigError(key, f"{uri!r}: the bucket {top!r} does not exist", "a bucket that exists (make it first)")
    remote = RemoteDir(uri.rstrip("/"), fs, path)
    if must_exist:
        try:
            has_config = fs.get_file_info(remote.join("config.yaml")).type == pafs.FileType.File
        except OSError as exc:
            raise ConfigError(key, f"{uri!r}: the store did not answer ({_first_line(exc)})", ALLOWED) from None
        if not has_config:
            raise ConfigError(key, f"{uri!r} holds no config.yaml", "the URI of an es_ray run directory")
    return remote


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def staging_dir(uri: str, reading: bool = False) -> Path:
    """The local copy of the run at `uri`: $ES_RAY_STAGING (default ~/.cache/es_ray/staging)
    / scheme / bucket / prefix; a copy only to read (evaluate, plot, a fork's source) is under
    read/ instead, so that reading a run never touches the copy a run of it is writing."""
    scheme, rest = SCHEME.match(uri).groups()
    root = Path(os.environ.get("ES_RAY_STAGING") or Path.home() / ".cache" / "es_ray" / "staging").expanduser()
    parts = [p for p in rest.split("/") if p not in ("", ".", "..")]
    return (root / "read" if reading else root) / scheme.lower() / Path(*parts)


def fresh_staging(uri: str, key: str, reading: bool = False) -> Path:
    """The staging copy of `uri`, made empty; a run's copy is refused (one ConfigError) while
    it holds files that may not have reached the URI (a run there that stopped before its last
    upload)."""
    local = staging_dir(uri, reading)
    if not reading and local.exists() and any(local.iterdir()) and not (local / UPLOADED).exists():
        raise ConfigError(
            key,
            f"the local copy {local} of {uri} holds files that may not have reached it",
            f"upload them there (e.g. aws s3 sync {local} {uri}) and remove that directory, or set ES_RAY_STAGING",
        )
    if local.exists():
        shutil.rmtree(local)
    local.mkdir(parents=True)
    return local


def reconcile_staging(remote: RemoteDir, warn=print) -> None:
    """A run's local copy of `remote` that a killed run left ahead of the URI (no UPLOADED
    mark): if its newest complete checkpoint is newer than the URI's, what the URI lacks is
    uploaded now (files, then each checkpoint's manifest last, as the run's own mirror does),
    so that the resume starts from it; else the URI's is the newer and the copy is left to
    `fresh_staging` to clear. Either way the newest complete checkpoint of the two wins."""
    from es_ray.runs.checkpoint import latest_valid

    local = staging_dir(remote.uri)
    if not local.is_dir() or (local / UPLOADED).exists() or not any(local.iterdir()):
        return
    newest = latest_valid(local, warn=lambda line: None)
    here = -1 if newest is None else newest.generation
    there = max((int(c[4:]) for c in remote_checkpoints(remote)), default=-1)
    if here <= there:
        warn(f"note: the local copy {local} of {remote.uri} is not ahead of it; the URI's checkpoints are used")
    else:
        warn(f"note: uploading checkpoint gen_{here:06d} and what else a stopped run left in {local} to {remote.uri}")
        mirror = Mirror(remote, local, {c: None for c in remote_checkpoints(remote)}, warn=warn)
        mirror.sync()
    (local / UPLOADED).touch()


def remote_checkpoints(remote: RemoteDir) -> list[str]:
    """The checkpoints at `remote` that count: those whose manifest was uploaded."""
    return sorted(
        name
        for rel in remote.files()
        if (name := checkpoint_of(rel)) is not None and rel == f"checkpoints/{name}/{MANIFEST}"
    )


def checkpoint_of(rel: str) -> str | None:
    """'gen_000012' for a path below checkpoints/gen_000012/, else None."""
    parts = rel.split("/")
    return parts[1] if len(parts) >= 3 and parts[0] == "checkpoints" and parts[1].startswith("gen_") else None


def pull(remote: RemoteDir, local: Path, warn=print) -> dict[str, str]:
    """The run at `remote` into `local` (an empty directory: `fresh_staging`): every file, and of the checkpoints those
    whose manifest was uploaded (each one without is reported and passed over). Returns the
    checkpoints pulled: name → their manifest's hash (what `Mirror` starts from)."""
    files = remote.files()
    by_checkpoint: dict[str, list[str]] = {}
    plain = []
    for rel in sorted(files):
        name = checkpoint_of(rel)
        (by_checkpoint.setdefault(name, []) if name else plain).append(rel)
    local.mkdir(parents=True, exist_ok=True)
    for rel in plain:
        remote.download(rel, local / rel)
    pulled = {}
    for name, rels in sorted(by_checkpoint.items()):
        if f"checkpoints/{name}/{MANIFEST}" not in rels:
            warn(f"warning: skipping checkpoint {name} at {remote.uri}: it has no {MANIFEST} (cut off mid-upload)")
            continue
        for rel in rels:
            remote.download(rel, local / rel)
        pulled[name] = _digest(local / "checkpoints" / name / MANIFEST)
    (local / UPLOADED).touch()
    return pulled


def local_copy(run: str | Path, key: str, warn=print) -> Path:
    """A run directory to read: `run` itself when local; a URI's run pulled into its reading
    copy."""
    if not is_uri(str(run)):
        return Path(run)
    remote = open_remote(str(run), key, must_exist=True)
    local = fresh_staging(remote.uri, key, reading=True)
    pull(remote, local, warn)
    return local


def split_checkpoint(uri: str) -> tuple[str, str | None]:
    """(the run's URI, 'gen_N') where `uri` names one of its checkpoints, else (uri, None)."""
    text = uri.rstrip("/")
    head, _, name = text.rpartition("/")
    if name.startswith("gen_") and head.endswith("/checkpoints"):
        return head[: -len("/checkpoints")], name
    return text, None


def local_source(source: str | Path, key: str, warn=print) -> Path:
    """A run or checkpoint directory to read: `source` itself when local; for a URI, its run
    pulled into its staging copy (and the checkpoint's folder there, where it names one)."""
    if not is_uri(str(source)):
        return Path(source)
    run_uri, checkpoint = split_checkpoint(str(source))
    local = local_copy(run_uri, key, warn)
    return local / "checkpoints" / checkpoint if checkpoint else local


def read_text(source: str | Path, key: str) -> str:
    """The text of a local file, or of the object at a URI."""
    if not is_uri(str(source)):
        return Path(source).read_text()
    fs, path = _filesystem(str(source), key)
    with fs.open_input_stream(path.strip("/")) as f:
        return f.read().decode()


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Mirror:
    """Uploads the run directory `local` to `remote` as it changes, from a thread: `request`
    after each committed generation (an upload starts at once, or after the one in progress),
    at least every `every_s` meanwhile, and `close` uploads what is left. A failed upload
    (the store down, no network) is one warning line; the run goes on, its files kept in
    `local`, and the next sync tries again."""

    def __init__(self, remote: RemoteDir, local: Path, checkpoints: dict[str, str] | None = None, warn=print):
        self.remote, self.local, self.warn = remote, Path(local), warn
        self._sent: dict[str, tuple[int, int]] = {}  # file → (size, mtime_ns) uploaded
        self._checkpoints = dict(checkpoints or {})  # checkpoint → its manifest's hash, as uploaded
        self._wake, self._stop = threading.Event(), threading.Event()
        self._lock = threading.Lock()  # one sync at a time: the thread's or close's
        self.failing: str | None = None  # the last failure, while uploads fail
        self._thread = threading.Thread(target=self._run, name="es_ray-mirror", daemon=True)

    def start(self) -> Mirror:
        (self.local / UPLOADED).unlink(missing_ok=True)  # from now on the copy runs ahead of the URI
        self._thread.start()
        return self

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(SYNC_EVERY_S)
            self._wake.clear()
            if not self._stop.is_set():
                self.try_sync()

    def try_sync(self) -> bool:
        """One sync; False (and one warning line, the first time) if it failed."""
        try:
            self.sync()
        except (OSError, ValueError) as exc:
            if self.failing is None:
                self.warn(
                    f"warning: uploading the run to {self.remote.uri} failed ({_first_line(exc)}); "
                    f"training goes on, its files are kept in {self.local} and uploaded when the store answers"
                )
            self.failing = _first_line(exc)
            return False
        if self.failing is not None:
            self.warn(f"note: uploads to {self.remote.uri} work again")
            self.failing = None
        return True

    def close(self, attempts: int = 3, wait_s: float = 2.0) -> bool:
        """Stop the thread and upload what is left (`attempts` tries); False if that failed."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()
        for attempt in range(attempts):
            if self.try_sync():
                (self.local / UPLOADED).touch()
                return True
            if attempt + 1 < attempts:
                time.sleep(wait_s)
        self.warn(
            f"warning: the run's last files did not reach {self.remote.uri}; they are in {self.local}: "
            f"upload that directory there (e.g. aws s3 sync) before resuming from the URI"
        )
        return False

    def sync(self) -> None:
        with self._lock:
            self._sync_files()
            self._sync_checkpoints()

    def _sync_files(self) -> None:
        for path in sorted(self.local.rglob("*")):
            rel = path.relative_to(self.local).as_posix()
            if not path.is_file() or rel.startswith("checkpoints/") or path.name.startswith("."):
                continue
            with contextlib.suppress(FileNotFoundError):  # replaced or removed meanwhile: next time
                st = path.stat()
                mark = (st.st_size, st.st_mtime_ns)
                if self._sent.get(rel) == mark:
                    continue
                upto = _whole_lines(path, st.st_size) if path.suffix == ".jsonl" else None
                self.remote.upload(path, rel, upto)
                self._sent[rel] = mark

    def _sync_checkpoints(self) -> None:
        from es_ray.runs.checkpoint import list_checkpoints

        here = {}
        for path in list_checkpoints(self.local):
            with contextlib.suppress(FileNotFoundError):  # pruned meanwhile
                here[path.name] = _digest(path / MANIFEST)
        for name, digest in here.items():
            if self._checkpoints.get(name) == digest:
                continue
            try:
                self._upload_checkpoint(name)
            except FileNotFoundError:  # pruned while it went up: what arrived goes too
                self.remote.delete(f"checkpoints/{name}")
                continue
            self._checkpoints[name] = digest
        for name in sorted(set(self._checkpoints) - set(here)):  # pruned here (checkpoint.keep)
            self.remote.delete(f"checkpoints/{name}")
            del self._checkpoints[name]

    def _upload_checkpoint(self, name: str) -> None:
        """Its files, then its manifest: until the manifest is there, the checkpoint is none. A
        checkpoint written again (the same generation after a resume) first loses its old
        manifest, so that no manifest ever names files it was not written with."""
        folder = self.local / "checkpoints" / name
        rel = f"checkpoints/{name}"
        self.remote.delete(f"{rel}/{MANIFEST}")
        for path in sorted(folder.iterdir()):
            if path.name != MANIFEST:
                self.remote.upload(path, f"{rel}/{path.name}")
        self.remote.upload(folder / MANIFEST, f"{rel}/{MANIFEST}")


def _whole_lines(path: Path, size: int) -> int:
    """The bytes of `path` up to its last newline (a line being appended is left for later)."""
    with open(path, "rb") as f:
        end = size
        while end > 0:
            start = max(0, end - 65536)
            f.seek(start)
            block = f.read(end - start)
            cut = block.rfind(b"\n")
            if cut >= 0:
                return start + cut + 1
            end = start
    return 0
