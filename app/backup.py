"""Backup, restore, subject export and subject erasure of one installation (``gaitdash data``).

Stop the server first: these commands work on the data directory and the database directly
and take no lock. The data they read is still read consistently (one snapshot for all rows:
a read transaction on SQLite's WAL, REPEATABLE READ on PostgreSQL; artifacts are immutable
files checked against their stored sha256), and what they write appears whole or not at all.

A backup is a tar file (gzip-compressed if its name ends in ``.gz``/``.tgz``)::

    db/<table>.json            every row of every table, ordered by primary key
    artifacts/<session>/<name> every artifact file the database refers to
    manifest.json              format, schema revision, row counts, sha256 of every member

Rows are JSON, so a backup made on SQLite restores into PostgreSQL and back. Datetimes are
ISO 8601 text; a JSON column's SQL NULL and JSON ``null`` both come back as SQL NULL (the
application reads both as ``None``).
"""

from __future__ import annotations

import base64
import gzip
import hashlib
import json
import os
import shutil
import tarfile
import tempfile
import zipfile
import zlib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, date, datetime
from datetime import time as dtime
from decimal import Decimal
from pathlib import Path, PurePosixPath
from typing import IO, Any

from sqlalchemy import (
    JSON,
    Column,
    Date,
    DateTime,
    Float,
    Integer,
    LargeBinary,
    MetaData,
    Numeric,
    Table,
    Time,
    func,
    insert,
    inspect,
    or_,
    select,
    text,
    tuple_,
)
from sqlalchemy.engine import Connection, Engine

from app.audit import Action, event_row, operator
from app.db import Database, migrate
from app.models import AuditEvent, utcnow
from app.settings import Settings
from app.storage import fsync_dir, sha256_file

__all__ = ["BACKUP_FORMAT", "EXPORT_FORMAT", "BackupError", "BackupResult", "ErasurePlan",
           "ExportResult", "RestoreResult", "backup", "erase_subject", "export_subject",
           "plan_erasure", "restore"]

BACKUP_FORMAT = "gaitdash-backup"
EXPORT_FORMAT = "gaitdash-subject-export"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
_VERSION_TABLE = "alembic_version"
_CHUNK = 1 << 20
#: What reading a truncated or garbled archive raises.
_DAMAGE: tuple[type[Exception], ...] = (tarfile.TarError, EOFError, zlib.error,
                                         gzip.BadGzipFile)
_MANIFEST_ERRORS: tuple[type[Exception], ...] = (KeyError, AssertionError, ValueError, *_DAMAGE)


class BackupError(Exception):
    """A backup, restore, export or erasure refused; the message says why and what to do."""


# -- rows as JSON ------------------------------------------------------------------------------

def _encode(value: Any) -> Any:
    """``json.dumps`` default: the column values JSON has no type for."""
    if isinstance(value, datetime | date | dtime):
        return value.isoformat()
    if isinstance(value, bytes | memoryview):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, Decimal):
        return str(value)
    raise TypeError(f"cannot store a {type(value).__name__} in a backup")


def _decode(column: Column[Any], value: Any) -> Any:
    """The inverse of :func:`_encode`, by the target column's type."""
    if value is None:
        return None
    t = column.type
    if isinstance(t, DateTime) and isinstance(value, str):
        return datetime.fromisoformat(value)
    if isinstance(t, Date) and isinstance(value, str):
        return date.fromisoformat(value)
    if isinstance(t, Time) and isinstance(value, str):
        return dtime.fromisoformat(value)
    if isinstance(t, LargeBinary) and isinstance(value, str):
        return base64.b64decode(value)
    if isinstance(t, Numeric) and not isinstance(t, Float) and isinstance(value, str):
        return Decimal(value)
    return value


def _json_bytes(doc: Any) -> bytes:
    return json.dumps(doc, default=_encode, ensure_ascii=False, indent=1).encode()


def _order(table: Table) -> list[Any]:
    cols = list(table.primary_key.columns) or [c for c in table.columns
                                               if not isinstance(c.type, JSON)]
    return cols


def _dump(conn: Connection, table: Table, where: Any = None) -> dict[str, Any]:
    stmt = select(table).order_by(*_order(table))
    if where is not None:
        stmt = stmt.where(where)
    names = [c.name for c in table.columns]
    rows = [list(r) for r in conn.execute(stmt)]
    return {"table": table.name, "columns": names,
            "primary_key": [c.name for c in table.primary_key.columns], "rows": rows}


def _reflect(conn: Connection) -> list[Table]:
    """The database's tables in dependency order (parents first), without Alembic's."""
    md = MetaData()
    md.reflect(bind=conn)
    return [t for t in md.sorted_tables if t.name != _VERSION_TABLE]


def _revision(conn: Connection) -> str | None:
    """The Alembic revision of the schema (None: never migrated)."""
    if not inspect(conn).has_table(_VERSION_TABLE):
        return None
    value = conn.execute(text(f"SELECT version_num FROM {_VERSION_TABLE}")).scalar()
    return None if value is None else str(value)


@contextmanager
def _snapshot(engine: Engine) -> Iterator[Connection]:
    """A connection whose every read sees one state of the database."""
    with engine.connect() as conn:
        if engine.dialect.name == "sqlite":
            # pysqlite begins transactions only before writes: begin one ourselves; in WAL mode
            # the first read fixes the snapshot.
            conn.execution_options(isolation_level="AUTOCOMMIT")
            conn.exec_driver_sql("BEGIN")
            try:
                yield conn
            finally:
                conn.exec_driver_sql("ROLLBACK")
        else:
            conn.execution_options(isolation_level="REPEATABLE READ", postgresql_readonly=True)
            with conn.begin():
                yield conn


def _existing(settings: Settings) -> Database:
    """The installation's database, refusing (rather than creating) a missing SQLite file."""
    from sqlalchemy.engine import make_url

    url = make_url(settings.database_url)
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:") \
            and not Path(url.database).is_file():
        raise BackupError(f"no database at {url.database} (wrong --data-dir or "
                          "--database-url?)")
    return Database(settings.database_url)


# -- files ---------------------------------------------------------------------------------------

class _HashingReader:
    """A file object that hashes what is read through it."""

    def __init__(self, f: IO[bytes]) -> None:
        self.f = f
        self.h = hashlib.sha256()
        self.n = 0

    def read(self, size: int = -1) -> bytes:
        data = self.f.read(size)
        self.h.update(data)
        self.n += len(data)
        return data


def _safe_relpath(relpath: str) -> PurePosixPath:
    p = PurePosixPath(relpath)
    if p.is_absolute() or not p.parts or any(part in ("", ".", "..") for part in p.parts):
        raise BackupError(f"unsafe artifact path {relpath!r}")
    return p


@contextmanager
def _atomic_output(out: Path) -> Iterator[Path]:
    """A temp file beside ``out`` (owner-only), renamed onto it on success, removed on error."""
    out = out.expanduser().resolve()
    if out.exists():
        raise BackupError(f"{out} exists: choose another name or remove it first")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".partial")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with tmp.open("rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, out)
        fsync_dir(out.parent)
    finally:
        tmp.unlink(missing_ok=True)


@dataclass(frozen=True)
class _ArtifactRef:
    relpath: str
    sha256: str
    size_bytes: int


def _artifact_refs(dumps: Mapping[str, dict[str, Any]]) -> list[_ArtifactRef]:
    d = dumps.get("artifacts")
    if d is None:
        return []
    i = {n: k for k, n in enumerate(d["columns"])}
    return [_ArtifactRef(r[i["relpath"]], r[i["sha256"]], int(r[i["size_bytes"]]))
            for r in d["rows"]]


def _problem(store_root: Path, ref: _ArtifactRef) -> str | None:
    """Why the artifact cannot be copied as it is (None: it can)."""
    path = store_root / _safe_relpath(ref.relpath)
    if not path.is_file():
        return "missing"
    if sha256_file(path) != ref.sha256:
        return "checksum mismatch"
    return None


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _gaitdash_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("gaitdash")
    except PackageNotFoundError:
        return "unknown"


# -- backup --------------------------------------------------------------------------------------

@dataclass
class BackupResult:
    path: Path
    tables: dict[str, int]
    artifacts: int
    artifact_bytes: int
    omitted: list[dict[str, str]] = field(default_factory=list)
    unreferenced: list[str] = field(default_factory=list)

    def summary(self) -> str:
        rows = ", ".join(f"{n} {t}" for t, n in self.tables.items())
        lines = [f"backed up {sum(self.tables.values())} rows ({rows}) and {self.artifacts} "
                 f"artifacts ({self.artifact_bytes / 1e6:.1f} MB) to {self.path}"]
        lines += [f"OMITTED {o['relpath']}: {o['reason']}" for o in self.omitted]
        if self.unreferenced:
            lines.append(f"not backed up: {len(self.unreferenced)} file(s) in the artifact "
                         f"directory no row refers to, e.g. {self.unreferenced[0]}")
        return "\n".join(lines)


def _open_tar_for_writing(tmp: Path, out: Path) -> tarfile.TarFile:
    if out.name.endswith((".gz", ".tgz")):
        return tarfile.open(tmp, "w:gz")
    return tarfile.open(tmp, "w")


def backup(settings: Settings, out: Path, *, skip_corrupt: bool = False) -> BackupResult:
    """Write a backup of ``settings``' database and artifacts to ``out`` (which must not exist).

    Every artifact is checked against its stored sha256 while it is copied. A missing or
    corrupt artifact fails the backup (nothing is written) with the list of them; with
    ``skip_corrupt`` those are left out and listed in the manifest and the result instead.
    """
    db = _existing(settings)
    try:
        with _snapshot(db.engine) as conn:
            revision = _revision(conn)
            if revision is None:
                raise BackupError(f"{_redact(settings.database_url)} has no gaitdash schema")
            dumps = {t.name: _dump(conn, t) for t in _reflect(conn)}
            dialect = db.engine.dialect.name
    finally:
        db.dispose()
    root = settings.artifact_dir
    refs = _artifact_refs(dumps)
    omitted: list[dict[str, str]] = []
    if skip_corrupt:
        for ref in refs:
            reason = _problem(root, ref)
            if reason is not None:
                omitted.append({"relpath": ref.relpath, "reason": reason})
    skip = {o["relpath"] for o in omitted}
    members: dict[str, dict[str, Any]] = {}
    problems: list[str] = []
    total = 0
    with _atomic_output(out) as tmp, _open_tar_for_writing(tmp, out) as tar:
        for name, doc in dumps.items():
            data = _json_bytes(doc)
            _add_bytes(tar, f"db/{name}.json", data)
            members[f"db/{name}.json"] = {"sha256": hashlib.sha256(data).hexdigest(),
                                          "size": len(data)}
        for ref in refs:
            if ref.relpath in skip:
                continue
            path = root / _safe_relpath(ref.relpath)
            try:
                st = path.stat()
                with path.open("rb") as f:
                    reader = _HashingReader(f)
                    info = tarfile.TarInfo(f"artifacts/{ref.relpath}")
                    info.size, info.mtime, info.mode = st.st_size, int(st.st_mtime), 0o600
                    tar.addfile(info, reader)
            except OSError as e:
                problems.append(f"{ref.relpath}: missing or unreadable ({e.strerror or e})")
                continue
            digest = reader.h.hexdigest()
            if digest != ref.sha256:
                problems.append(f"{ref.relpath}: checksum mismatch (stored {ref.sha256[:12]}…, "
                                f"file {digest[:12]}…)")
            members[f"artifacts/{ref.relpath}"] = {"sha256": digest, "size": reader.n}
            total += reader.n
        if problems:
            raise BackupError("corrupt artifacts, no backup written:\n  " + "\n  ".join(problems)
                              + "\n(--skip-corrupt writes the backup without them)")
        counts = {n: len(d["rows"]) for n, d in dumps.items()}
        manifest = {"format": BACKUP_FORMAT, "version": FORMAT_VERSION, "created_at": _now(),
                    "gaitdash_version": _gaitdash_version(),
                    "database": {"dialect": dialect, "revision": revision},
                    "tables": counts,
                    "artifacts": len(refs) - len(omitted), "omitted": omitted,
                    "members": members}
        _add_bytes(tar, MANIFEST, _json_bytes(manifest))
    known = {r.relpath for r in refs}
    unreferenced = sorted(p.relative_to(root).as_posix() for p in root.rglob("*")
                          if p.is_file() and p.relative_to(root).as_posix() not in known) \
        if root.is_dir() else []
    return BackupResult(out, counts, len(refs) - len(omitted), total, omitted,
                        unreferenced)


def _add_bytes(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    import io

    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = len(data), int(datetime.now(UTC).timestamp()), 0o600
    tar.addfile(info, io.BytesIO(data))


def _redact(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


# -- restore -------------------------------------------------------------------------------------

@dataclass
class RestoreResult:
    tables: dict[str, int]
    artifacts: int
    artifact_bytes: int
    omitted: list[dict[str, str]]

    def summary(self, settings: Settings) -> str:
        lines = [f"restored {sum(self.tables.values())} rows and {self.artifacts} artifacts "
                 f"({self.artifact_bytes / 1e6:.1f} MB) into {settings.data_dir} "
                 f"({_redact(settings.database_url)})"]
        lines += [f"the backup had left out {o['relpath']} ({o['reason']}): its session "
                  "will lack that file" for o in self.omitted]
        return "\n".join(lines)


def _rows_present(conn: Connection, tables: Sequence[Table]) -> list[str]:
    return [f"{t.name}: {n} rows" for t in tables
            if (n := conn.execute(select(func.count()).select_from(t)).scalar_one())]


def _target_contents(conn: Connection, tables: Sequence[Table], artifact_dir: Path) -> list[str]:
    found = _rows_present(conn, tables)
    if artifact_dir.is_dir() and any(artifact_dir.iterdir()):
        found.append(f"{artifact_dir} is not empty")
    return found


def _read_manifest(tar: tarfile.TarFile, path: Path) -> dict[str, Any]:
    try:
        member = tar.getmember(MANIFEST)
        f = tar.extractfile(member)
        assert f is not None
        manifest: dict[str, Any] = json.loads(f.read())
    except _MANIFEST_ERRORS as e:
        raise BackupError(f"{path}: no readable {MANIFEST}: not a gaitdash backup, or a "
                          f"truncated one ({e}); nothing was restored") from e
    if manifest.get("format") != BACKUP_FORMAT:
        raise BackupError(f"{path} is not a gaitdash backup (format "
                          f"{manifest.get('format')!r})")
    if manifest.get("version") != FORMAT_VERSION:
        raise BackupError(f"{path}: backup format version {manifest.get('version')} is not "
                          f"supported (this gaitdash reads version {FORMAT_VERSION})")
    return manifest


def _copy_verified(src: IO[bytes], dest: Path) -> tuple[str, int]:
    dest.parent.mkdir(parents=True, exist_ok=True)
    h = hashlib.sha256()
    n = 0
    with os.fdopen(os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "wb") as f:
        while chunk := src.read(_CHUNK):
            h.update(chunk)
            n += len(chunk)
            f.write(chunk)
        f.flush()
        os.fsync(f.fileno())
    return h.hexdigest(), n


def _unpack(tar: tarfile.TarFile, manifest: dict[str, Any], staging: Path, path: Path
            ) -> tuple[dict[str, dict[str, Any]], int]:
    """Every member checked against the manifest: table dumps in memory, artifacts staged."""
    expected: dict[str, dict[str, Any]] = manifest["members"]
    dumps: dict[str, dict[str, Any]] = {}
    seen: set[str] = set()
    total = 0
    for member in tar:
        name = member.name
        if name == MANIFEST:
            continue
        if name not in expected or name in seen or not member.isfile():
            raise BackupError(f"{path}: unexpected member {name!r} (not in the manifest, "
                              "repeated or not a file); nothing was restored")
        seen.add(name)
        src = tar.extractfile(member)
        assert src is not None
        if name.startswith("db/") and name.endswith(".json"):
            data = src.read()
            digest, n = hashlib.sha256(data).hexdigest(), len(data)
        elif name.startswith("artifacts/"):
            rel = _safe_relpath(name.removeprefix("artifacts/"))
            digest, n = _copy_verified(src, staging / "artifacts" / rel)
            total += n
        else:
            raise BackupError(f"{path}: unexpected member {name!r}; nothing was restored")
        if digest != expected[name]["sha256"] or n != expected[name]["size"]:
            raise BackupError(f"{path} is damaged: {name} has sha256 {digest[:16]}… "
                              f"({n} bytes), the manifest says "
                              f"{expected[name]['sha256'][:16]}… ({expected[name]['size']} "
                              "bytes); nothing was restored")
        if name.startswith("db/"):
            dumps[name[3:-5]] = json.loads(data)
    missing = sorted(set(expected) - seen)
    if missing:
        raise BackupError(f"{path} is incomplete: {', '.join(missing[:5])} missing; "
                          "nothing was restored")
    omitted = {o["relpath"] for o in manifest.get("omitted", [])}
    for ref in _artifact_refs(dumps):
        m = expected.get(f"artifacts/{ref.relpath}")
        if m is None and ref.relpath not in omitted:
            raise BackupError(f"{path}: artifact {ref.relpath} is in the database dump but not "
                              "in the backup; nothing was restored")
        if m is not None and m["sha256"] != ref.sha256:
            raise BackupError(f"{path}: artifact {ref.relpath} differs from the checksum its "
                              "database row records; nothing was restored")
    listed = {f"artifacts/{r.relpath}" for r in _artifact_refs(dumps)}
    extra = sorted(n for n in expected if n.startswith("artifacts/") and n not in listed)
    if extra:
        raise BackupError(f"{path}: {extra[0]} belongs to no artifact row; nothing was restored")
    return dumps, total


def _insert_table(conn: Connection, table: Table, dump: dict[str, Any]) -> int:
    cols = {c.name: c for c in table.columns}
    unknown = [n for n in dump["columns"] if n not in cols]
    if unknown:
        raise BackupError(f"table {table.name}: columns {unknown} do not exist in this "
                          "installation's schema")
    if not dump["rows"]:
        return 0
    # A copy whose JSON columns write None as SQL NULL (not the JSON text 'null').
    target = Table(table.name, MetaData(), *[
        Column(c.name, type(c.type)(none_as_null=True) if isinstance(c.type, JSON) else c.type,
               primary_key=c.primary_key) for c in table.columns if c.name in dump["columns"]])
    names = dump["columns"]
    rows = [{n: _decode(cols[n], v) for n, v in zip(names, row, strict=True)}
            for row in dump["rows"]]
    conn.execute(target.insert(), rows)
    if conn.dialect.name == "postgresql":
        for c in table.primary_key.columns:
            if isinstance(c.type, Integer):
                seq = conn.execute(text("SELECT pg_get_serial_sequence(:t, :c)"),
                                   {"t": table.name, "c": c.name}).scalar()
                if seq:
                    conn.execute(text(f'SELECT setval(:s, (SELECT COALESCE(MAX("{c.name}"), 0) '
                                      f'+ 1 FROM "{table.name}"), false)'), {"s": seq})
    return len(rows)


def restore(archive: Path, settings: Settings, *, force: bool = False) -> RestoreResult:
    """Restore ``archive`` into ``settings``' data directory and database.

    The database is migrated first and must be at the backup's schema revision. The target
    must be empty (no rows, no artifacts) unless ``force``, which replaces what is there.
    Every member is checked against the manifest before anything is written; the rows go in
    one transaction, and the artifact directory is swapped in by a rename inside it.
    """
    archive = archive.expanduser().resolve()
    if not archive.is_file():
        raise BackupError(f"{archive} does not exist")
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    try:
        tar = tarfile.open(archive, "r:*")  # noqa: SIM115 (closed by the with below)
    except tarfile.TarError as e:
        raise BackupError(f"{archive} is not a gaitdash backup: {e}") from e
    with tar:
        manifest = _read_manifest(tar, archive)
        migrate(settings.database_url)
        db = Database(settings.database_url)
        try:
            with db.engine.connect() as conn:
                revision = _revision(conn)
                tables = _reflect(conn)
                present = _target_contents(conn, tables, settings.artifact_dir)
            wanted = manifest["database"]["revision"]
            if revision != wanted:
                raise BackupError(f"the backup is at schema revision {wanted}, this "
                                  f"installation at {revision}: restore with the gaitdash "
                                  "version that wrote it, then start the new version's server "
                                  "(it migrates)")
            if present and not force:
                raise BackupError("the target is not empty (" + "; ".join(present) + "): "
                                  "restore into a new data directory and database, or pass "
                                  "--force to replace its contents")
            staging = Path(tempfile.mkdtemp(prefix=".restore-", dir=settings.data_dir))
            try:
                try:
                    dumps, total = _unpack(tar, manifest, staging, archive)
                except _DAMAGE as e:
                    raise BackupError(f"{archive} is damaged ({e}); nothing was restored") \
                        from e
                counts = _load(db, dumps, staging, settings.artifact_dir, force=force)
            finally:
                shutil.rmtree(staging, ignore_errors=True)
        finally:
            db.dispose()
    omitted = list(manifest.get("omitted", []))
    return RestoreResult(counts, len(_artifact_refs(dumps)) - len(omitted), total, omitted)


def _load(db: Database, dumps: dict[str, dict[str, Any]], staging: Path, artifact_dir: Path,
          *, force: bool) -> dict[str, int]:
    new = staging / "artifacts"
    new.mkdir(exist_ok=True)
    previous = staging / "previous-artifacts"
    swapped = False

    def swap_in() -> None:
        nonlocal swapped
        if artifact_dir.exists():
            os.rename(artifact_dir, previous)
        os.rename(new, artifact_dir)
        swapped = True
        fsync_dir(artifact_dir.parent)

    def swap_back() -> None:
        os.rename(artifact_dir, new)
        if previous.exists():
            os.rename(previous, artifact_dir)

    try:
        with db.engine.begin() as conn:
            tables = _reflect(conn)
            by_name = {t.name: t for t in tables}
            unknown = sorted(set(dumps) - set(by_name))
            if unknown:
                raise BackupError(f"tables {unknown} of the backup do not exist here")
            if force:
                for t in reversed(tables):
                    conn.execute(t.delete())
            elif _rows_present(conn, tables):
                raise BackupError("the target database stopped being empty (is a server "
                                  "running?); nothing was restored")
            counts = {t.name: _insert_table(conn, t, dumps[t.name]) for t in tables
                      if t.name in dumps}
            swap_in()
    except BaseException:
        if swapped:
            swap_back()
        raise
    return counts


# -- one subject: export and erasure ---------------------------------------------------------------

def _subject_rows(conn: Connection, code: str, owner: str | None = None
                  ) -> tuple[list[Table], dict[str, dict[str, Any]]]:
    """The subject's row and every row that refers to it, directly or through other rows
    (sessions → artifacts, jobs, analyses, and whatever later tables point at them).

    Codes are per account: ``owner`` (a user name) picks one account's subject; without it
    the code must name exactly one subject."""
    tables = _reflect(conn)
    by_name = {t.name: t for t in tables}
    subjects = by_name.get("subjects")
    if subjects is None:
        raise BackupError("the database has no subjects table (never migrated?)")
    where = subjects.c.code == code
    users = by_name.get("users")
    names: dict[Any, str] = dict(conn.execute(select(users.c.id, users.c.username)).all()) \
        if users is not None else {}
    if owner is not None:
        ids = [i for i, n in names.items() if n == owner]
        if not ids:
            raise BackupError(f"no account {owner!r}")
        where = where & (subjects.c.created_by == ids[0])
    out = {"subjects": _dump(conn, subjects, where)}
    found = out["subjects"]["rows"]
    if not found:
        raise BackupError(f"no subject with code {code!r}" + (f" of {owner}" if owner else ""))
    if len(found) > 1:
        i = out["subjects"]["columns"].index("created_by")
        accounts = ", ".join(sorted(names.get(r[i], str(r[i])) for r in found))
        raise BackupError(f"{len(found)} accounts have a subject {code!r} ({accounts}): "
                          "name one with --owner USERNAME")
    values: dict[tuple[str, str], list[Any]] = {}

    def column_values(table: str, column: str) -> list[Any]:
        key = (table, column)
        if key not in values:
            d = out[table]
            i = d["columns"].index(column)
            values[key] = [r[i] for r in d["rows"]]
        return values[key]

    for t in tables:
        if t.name in out:
            continue
        conds = [fk.parent.in_(column_values(fk.column.table.name, fk.column.name))
                 for fk in t.foreign_keys
                 if fk.column.table.name in out and fk.column.table.name != t.name]
        if conds:
            dump = _dump(conn, t, or_(*conds))
            if dump["rows"]:
                out[t.name] = dump
    return tables, out


@dataclass
class ExportResult:
    path: Path
    code: str
    tables: dict[str, int]
    artifacts: int
    artifact_bytes: int

    def summary(self) -> str:
        rows = ", ".join(f"{n} {t}" for t, n in self.tables.items())
        return (f"exported subject {self.code}: {rows}; {self.artifacts} artifact files "
                f"({self.artifact_bytes / 1e6:.1f} MB) to {self.path}")


_README = """\
Everything this gaitdash installation holds about subject {code}, exported {created_at}
for a data-access request.

tables/<table>.json   the database rows: the subject, their sessions and every row that
                      refers to those sessions (analyses, artifacts, jobs). Each file has
                      "columns" and "rows"; times are ISO 8601 (UTC).
artifacts/<session id>/<file>
                      the files of each session: recording.gaitdash.zip (the imported
                      recording, a gaitdash session export that any gaitdash can import),
                      analysis.npz (the analysis arrays, NumPy), upload.* (the file as
                      uploaded) or upload-set.zip (the files of a set, e.g. Xsens exports).
manifest.json         the SHA-256 of every other file in this archive.
"""


def export_subject(settings: Settings, code: str, out: Path, owner: str | None = None
                   ) -> ExportResult:
    """Write a ZIP of everything of subject ``code`` to ``out`` (which must not exist).

    Artifacts are checked against their stored sha256 while copied; a missing or corrupt one
    fails the export (nothing is written)."""
    db = _existing(settings)
    try:
        with _snapshot(db.engine) as conn:
            _, rows = _subject_rows(conn, code, owner)
    finally:
        db.dispose()
    created = _now()
    members: dict[str, dict[str, Any]] = {}
    total = 0
    refs = _artifact_refs(rows)
    with _atomic_output(out) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        def put(name: str, data: bytes) -> None:
            zf.writestr(name, data)
            members[name] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}

        put("README.txt", _README.format(code=code, created_at=created).encode())
        for name, dump in rows.items():
            put(f"tables/{name}.json", _json_bytes(dump))
        for ref in refs:
            path = settings.artifact_dir / _safe_relpath(ref.relpath)
            if not path.is_file():
                raise BackupError(f"artifact {ref.relpath} is missing; no export written")
            info = zipfile.ZipInfo(f"artifacts/{ref.relpath}",
                                   datetime.fromtimestamp(path.stat().st_mtime).timetuple()[:6])
            info.file_size = path.stat().st_size
            already = path.suffix in (".zip", ".npz", ".gz")
            info.compress_type = zipfile.ZIP_STORED if already else zipfile.ZIP_DEFLATED
            with path.open("rb") as f, zf.open(info, "w") as dst:
                reader = _HashingReader(f)
                while chunk := reader.read(_CHUNK):
                    dst.write(chunk)
            digest = reader.h.hexdigest()
            if digest != ref.sha256:
                raise BackupError(f"artifact {ref.relpath} fails its checksum (stored "
                                  f"{ref.sha256[:12]}…, file {digest[:12]}…); no export "
                                  "written")
            members[info.filename] = {"sha256": digest, "size": reader.n}
            total += reader.n
        counts = {n: len(d["rows"]) for n, d in rows.items()}
        put(MANIFEST, _json_bytes({"format": EXPORT_FORMAT, "version": FORMAT_VERSION,
                                   "subject_code": code, "created_at": created,
                                   "gaitdash_version": _gaitdash_version(),
                                   "tables": counts, "members": members}))
        # before the archive appears: no export without its audit events
        _audit_sessions(settings, "export", rows, kind="subject")
    return ExportResult(out, code, counts, len(refs), total)


def _session_ids(rows: Mapping[str, dict[str, Any]]) -> list[str]:
    d = rows.get("sessions")
    return [] if d is None else [r[d["columns"].index("id")] for r in d["rows"]]


def _subject_id(rows: Mapping[str, dict[str, Any]]) -> str:
    d = rows["subjects"]
    return str(d["rows"][0][d["columns"].index("id")])


def _audit_events(action: Action, rows: Mapping[str, dict[str, Any]], **detail: Any
                  ) -> list[dict[str, Any]]:
    """One event per session of the subject (one without a session if they have none); by
    the subject's internal id, never their code."""
    who, subject_id = operator(), _subject_id(rows)
    sessions: list[str | None] = [*_session_ids(rows)] or [None]
    return [event_row(who, action, sid, subject_id=subject_id, **detail) for sid in sessions]


def _audit_sessions(settings: Settings, action: Action, rows: Mapping[str, dict[str, Any]],
                    **detail: Any) -> None:
    db = _existing(settings)
    try:
        with db.engine.begin() as conn:
            conn.execute(insert(AuditEvent), _audit_events(action, rows, **detail))
    finally:
        db.dispose()


@dataclass
class ErasurePlan:
    """What erasing one subject removes: rows per table, the sessions, their folders."""

    code: str
    rows: dict[str, dict[str, Any]]
    folders: list[Path]
    files: list[Path]
    file_bytes: int
    done: bool = False
    leftovers: list[Path] = field(default_factory=list)

    def sessions(self) -> list[dict[str, Any]]:
        d = self.rows.get("sessions")
        if d is None:
            return []
        return [dict(zip(d["columns"], r, strict=True)) for r in d["rows"]]

    def describe(self) -> str:
        verb = "removed" if self.done else "would remove"
        counts = ", ".join(f"{len(d['rows'])} {t}" for t, d in self.rows.items())
        lines = [f"{verb} subject {self.code}: {counts}; {len(self.files)} files "
                 f"({self.file_bytes / 1e6:.1f} MB) in {len(self.folders)} session folders"]
        for s in self.sessions():
            lines.append(f"  session {s['id']}  {s['recorded_at']}  {s['state']:<11} "
                         f"{s['source_filename']}")
        if not self.done:
            lines.append("nothing was changed: pass --yes to erase")
        else:
            lines.append("backups and exports made before now still hold this subject's data")
            lines.append("the audit log keeps its events of these sessions (ids only) and "
                         "records this erasure")
        lines += [f"COULD NOT REMOVE {p}" for p in self.leftovers]
        return "\n".join(lines)


def _plan(conn: Connection, settings: Settings, code: str, owner: str | None = None
          ) -> tuple[list[Table], ErasurePlan]:
    tables, rows = _subject_rows(conn, code, owner)
    sessions = rows.get("sessions", {"columns": ["id"], "rows": []})
    i = sessions["columns"].index("id")
    folders = [settings.artifact_dir / _safe_relpath(r[i]) for r in sessions["rows"]]
    files = {p for f in folders if f.is_dir() for p in f.rglob("*") if p.is_file()}
    artifacts = [settings.artifact_dir / _safe_relpath(a.relpath) for a in _artifact_refs(rows)]
    files |= {p for p in artifacts if p.is_file()}  # wherever a row says they are
    return tables, ErasurePlan(code, rows, folders, sorted(files),
                               sum(p.stat().st_size for p in files))


def plan_erasure(settings: Settings, code: str, owner: str | None = None) -> ErasurePlan:
    """What :func:`erase_subject` would remove; changes nothing."""
    db = _existing(settings)
    try:
        with _snapshot(db.engine) as conn:
            return _plan(conn, settings, code, owner)[1]
    finally:
        db.dispose()


def _pk_condition(table: Table, dump: dict[str, Any]) -> Any:
    pk = list(table.primary_key.columns)
    idx = [dump["columns"].index(c.name) for c in pk]
    keys = [tuple(r[i] for i in idx) for r in dump["rows"]]
    if len(pk) == 1:
        return pk[0].in_([k[0] for k in keys])
    return tuple_(*pk).in_(keys)


def _revoke_links(conn: Connection, tables: Sequence[Table],
                  rows: Mapping[str, dict[str, Any]]) -> None:
    """Review links name a session by id (no foreign key: they outlive it as audit facts):
    those of erased sessions are revoked (a running server cuts their sockets within
    seconds)."""
    creds = next((t for t in tables if t.name == "credentials"), None)
    sessions = rows.get("sessions")
    if creds is None or not sessions or not sessions["rows"]:
        return
    i = sessions["columns"].index("id")
    ids = [r[i] for r in sessions["rows"]]
    conn.execute(creds.update().where(creds.c.session_id.in_(ids),
                                      creds.c.revoked_at.is_(None))
                 .values(revoked_at=utcnow()))


def erase_subject(settings: Settings, code: str, owner: str | None = None) -> ErasurePlan:
    """Delete subject ``code``, every row that refers to them and their session folders;
    the audit log keeps its rows (ids only) and gains an ``erase`` event per session.

    The rows go in one transaction (children first); the folders after it commits. A folder
    that cannot be removed is listed in the result's ``leftovers`` (the rows are gone then:
    run nothing else, remove the folder by hand)."""
    db = _existing(settings)
    try:
        with db.engine.begin() as conn:
            tables, plan = _plan(conn, settings, code, owner)
            for t in reversed(tables):
                dump = plan.rows.get(t.name)
                if dump is None or not dump["rows"]:
                    continue
                if not t.primary_key.columns:
                    raise BackupError(f"table {t.name} has no primary key: cannot erase "
                                      "its rows one by one")
                n = conn.execute(t.delete().where(_pk_condition(t, dump))).rowcount
                if n != len(dump["rows"]):
                    raise BackupError(f"{t.name}: {n} rows deleted, {len(dump['rows'])} "
                                      "expected (is a server running?); nothing was erased")
            # in the same transaction: no erasure without its audit events, which stay
            conn.execute(insert(AuditEvent), _audit_events("erase", plan.rows))
            _revoke_links(conn, tables, plan.rows)
    finally:
        db.dispose()
    for folder in plan.folders:
        shutil.rmtree(folder, ignore_errors=True)
    for path in plan.files:
        path.unlink(missing_ok=True)
    plan.leftovers = [p for p in [*plan.folders, *plan.files] if p.exists()]
    plan.done = True
    return plan
