"""The history database: campaigns per drive and their models per line speed, through
SQLAlchemy Core, one schema for SQLite (the embedded default) and PostgreSQL (a plant's).

No rig logic here: rows in, rows out. A campaign is stored exactly once by its ``uid``
(written into ``campaign.json`` when it starts): storing it again replaces its line speeds
(a resumed campaign has more of them) in one transaction, so two writers of the same
campaign leave one copy. SQLite runs in WAL mode, every write transaction starts with
``BEGIN IMMEDIATE`` and waits ``busy_timeout`` for the lock: two rigs on one file queue
instead of failing. The schema carries its version (``ramprig_schema``); opening a database
upgrades it step by step (``MIGRATIONS``) under a lock, and one newer than this rig is
refused rather than written.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import EXIT_RUN_FAILED, RigError, one_line

SCHEMA_VERSION = 3
SPEED_FIELDS = (
    "status", "reason", "order", "gain", "gain_std", "t_eq_s", "t_eq_std_s", "wn_rad_s",
    "wn_std_rad_s", "zeta", "zeta_std", "delay_s", "delay_std_s", "fit_percent", "ramp_time_s",
    "saturated_samples", "rate_limited", "usable", "advance_s", "setpoint_factor", "residual_mm",
)  # fmt: skip
"""What a line speed's row holds besides its speed and ``a`` (the model's coefficients)."""
CAMPAIGN_FIELDS = (
    "uid", "drive_id", "drive_name", "bench", "folder", "host", "started_utc", "finished_utc",
    "config_hash", "status", "halted", "versions",
)  # fmt: skip


class HistoryError(RigError):
    """The history database cannot be reached or read (the campaign itself is unharmed)."""

    exit_code = EXIT_RUN_FAILED


@dataclass(frozen=True)
class StoredCampaign:
    seq: int
    """Insertion order: the tie-break for campaigns started in the same second."""
    uid: str
    drive_id: str
    drive_name: str
    bench: str
    folder: str
    host: str
    started_utc: str
    finished_utc: str
    config_hash: str
    status: str
    halted: str
    versions: dict[str, str]
    speeds: tuple[dict[str, Any], ...]
    """Rows as written, in run order: ``run``, ``line_speed_m_min``, ``a`` and
    ``SPEED_FIELDS``."""
    baseline: bool = False
    """Marked as the drive's baseline (``rig history --baseline``)."""
    feedback_read: str | None = None
    """How the campaign read its feedback: ``feedback_sampled``'s rule, or "bus"; None for
    one stored before the history kept it (read after the cycle)."""


def _tables():  # type: ignore[no-untyped-def]
    import sqlalchemy as sa

    md = sa.MetaData()
    schema = sa.Table("ramprig_schema", md, sa.Column("version", sa.Integer, nullable=False))
    campaigns = sa.Table(
        "campaigns",
        md,
        sa.Column("seq", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("uid", sa.String(64), nullable=False, unique=True),
        sa.Column("drive_id", sa.String(200), nullable=False, index=True),
        sa.Column("drive_name", sa.String(200), nullable=False),
        sa.Column("bench", sa.String(1000), nullable=False),
        sa.Column("folder", sa.String(1000), nullable=False),
        sa.Column("host", sa.String(200), nullable=False),
        sa.Column("started_utc", sa.String(40), nullable=False),
        sa.Column("finished_utc", sa.String(40), nullable=False),
        sa.Column("config_hash", sa.String(64), nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("halted", sa.Text, nullable=False),
        sa.Column("versions", sa.Text, nullable=False),
        sa.Column("feedback_read", sa.String(20)),
    )
    speeds = sa.Table(
        "speeds",
        md,
        sa.Column(
            "campaign_seq",
            sa.Integer,
            sa.ForeignKey("campaigns.seq", ondelete="CASCADE"),
            primary_key=True,
        ),
        sa.Column("run", sa.Integer, primary_key=True),  # a speed may come twice in a campaign
        sa.Column("line_speed_m_min", sa.Float, nullable=False),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("reason", sa.Text, nullable=False),
        sa.Column("order", sa.Integer),
        *(sa.Column(name, sa.Float) for name in SPEED_FIELDS[3:15]),
        sa.Column("saturated_samples", sa.Integer),
        sa.Column("rate_limited", sa.Boolean),
        sa.Column("usable", sa.Boolean),
        *(sa.Column(name, sa.Float) for name in SPEED_FIELDS[18:]),
        sa.Column("a", sa.Text),
    )
    baselines = sa.Table(
        "baselines",
        md,
        sa.Column("drive_id", sa.String(200), primary_key=True),
        sa.Column("campaign_uid", sa.String(64), nullable=False),
        sa.Column("marked_utc", sa.String(40), nullable=False),
    )
    return md, schema, campaigns, speeds, baselines


def _v1(conn: Any) -> None:
    """Campaigns and their line speeds."""
    _, schema, campaigns, speeds, _ = _tables()
    for table in (schema, campaigns, speeds):
        table.create(conn, checkfirst=True)


def _v2(conn: Any) -> None:
    """Baselines marked by hand (before: always the drive's first campaign)."""
    _tables()[4].create(conn, checkfirst=True)


def _v3(conn: Any) -> None:
    """How each campaign read its feedback (``feedback_sampled``): campaigns read by another
    rule than their baseline are not compared with it."""
    import sqlalchemy as sa

    if "feedback_read" not in {c["name"] for c in sa.inspect(conn).get_columns("campaigns")}:
        conn.execute(sa.text("ALTER TABLE campaigns ADD COLUMN feedback_read VARCHAR(20)"))


MIGRATIONS: tuple[Callable[[Any], None], ...] = (_v1, _v2, _v3)
"""``MIGRATIONS[k]`` brings a database from version k to k + 1."""


def database_url(url: str | None, default_file: Path) -> str:
    """A URL for SQLAlchemy: the default SQLite file, a path, or a URL as given (plain
    ``postgresql://`` means psycopg 3, the driver ramprig installs with ``[postgres]``)."""
    if url is None:
        return f"sqlite:///{default_file}"
    if "://" not in url:
        return f"sqlite:///{Path(url)}"
    scheme, rest = url.split("://", 1)
    if scheme in ("postgresql", "postgres"):
        return f"postgresql+psycopg://{rest}"
    return url


def shown(url: str) -> str:
    """The URL without its password, for messages."""
    try:
        import sqlalchemy as sa

        return sa.make_url(url).render_as_string(hide_password=True)
    except Exception:  # an unparsable URL is shown as given up to the scheme
        return url.split("://", 1)[0] + "://..."


def check_url(url: str) -> None:
    """A URL SQLAlchemy cannot parse, a database it has no dialect for, or a driver that is
    not installed: ``RigError`` before a campaign, instead of a warning after all its runs on
    the drive. (A server that is down is found at the campaign's end: no error of the
    config, and the campaign's files are kept for ``rig history sync``.)"""
    import sqlalchemy as sa

    try:
        dialect = sa.make_url(url).get_dialect()
    except Exception as exc:
        raise RigError(f"history URL {shown(url)}: {one_line(exc)}") from None
    try:
        dialect.import_dbapi()
    except ImportError as exc:
        raise RigError(_no_driver(url, exc)) from None


def _no_driver(url: str, exc: ImportError) -> str:
    return (f"history {shown(url)}: its driver is not installed ({exc}); for PostgreSQL: "
            "pip install 'ramprig[postgres]'")  # fmt: skip


class HistoryDB:
    """One open database. ``connect_timeout_s`` bounds how long a server that is down can
    hold a campaign's end; ``busy_timeout_s`` how long a SQLite writer waits for another."""

    def __init__(self, url: str, *, connect_timeout_s: float = 5.0, busy_timeout_s: float = 30.0):
        self.url = url
        try:
            import sqlalchemy as sa
            from sqlalchemy import event
        except ImportError as exc:  # pragma: no cover - a dependency of ramprig
            raise HistoryError(f"the history needs SQLAlchemy: {exc}") from None
        self._sa = sa
        _, self._schema, self._campaigns, self._speeds, self._baselines = _tables()
        try:
            parsed = sa.make_url(url)
        except Exception as exc:
            raise HistoryError(f"history URL {url!r}: {exc}") from None
        backend = parsed.get_backend_name()
        args: dict[str, Any] = {}
        if backend == "sqlite":
            db_file = parsed.database
            if db_file and db_file != ":memory:":
                try:
                    Path(db_file).parent.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise HistoryError(f"history file {db_file}: {exc.strerror}") from None
            args["timeout"] = busy_timeout_s
        elif backend == "postgresql":  # a server that hangs is a failure, not a wait
            args["connect_timeout"] = max(1, round(connect_timeout_s))
            args["options"] = f"-c statement_timeout={int(busy_timeout_s * 1000)}"
        try:
            self.engine = sa.create_engine(url, connect_args=args, pool_pre_ping=True)
        except ImportError as exc:
            raise HistoryError(_no_driver(url, exc)) from None
        except Exception as exc:
            raise HistoryError(f"history URL {shown(url)}: {exc}") from None
        self.backend = backend
        if backend == "sqlite":

            @event.listens_for(self.engine, "connect")
            def _sqlite_connect(dbapi_conn: Any, _record: Any) -> None:
                dbapi_conn.isolation_level = None  # transactions by the "begin" hook below
                cursor = dbapi_conn.cursor()
                cursor.execute("PRAGMA journal_mode=WAL")
                cursor.execute("PRAGMA foreign_keys=ON")
                cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
                cursor.close()

            @event.listens_for(self.engine, "begin")
            def _sqlite_begin(conn: Any) -> None:
                conn.exec_driver_sql("BEGIN IMMEDIATE")

        self.version = self._upgrade()

    @property
    def shown(self) -> str:
        """Its URL without the password."""
        return shown(self.url)

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> HistoryDB:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _begin(self) -> Iterator[Any]:
        """A transaction; a database that cannot be reached is a HistoryError."""
        sa = self._sa
        try:
            with self.engine.begin() as conn:
                yield conn
        except sa.exc.IntegrityError:
            raise  # two writers of one campaign: ``store`` looks again
        except sa.exc.DBAPIError as exc:  # the driver's errors: unreachable, refused, locked
            raise HistoryError(f"history {shown(self.url)}: {_reason(exc)}") from None

    def _upgrade(self) -> int:
        sa = self._sa
        with self._begin() as conn:
            if self.backend == "postgresql":  # one migrating process at a time
                conn.execute(sa.text("SELECT pg_advisory_xact_lock(724013)"))
            tables = set(sa.inspect(conn).get_table_names())
            if "ramprig_schema" in tables:
                found = conn.execute(sa.select(self._schema.c.version)).scalar()
                version = int(found or 0)
            elif tables & {"campaigns", "speeds"}:
                raise HistoryError(
                    f"history {shown(self.url)}: has tables of its own but no ramprig_schema; "
                    "not a ramprig history"
                )
            else:
                version = 0
            if version > SCHEMA_VERSION:
                raise HistoryError(
                    f"history {shown(self.url)}: schema version {version} is newer than this "
                    f"rig's ({SCHEMA_VERSION}); upgrade ramprig to write to it"
                )
            for step in MIGRATIONS[version:]:
                step(conn)
            if version < SCHEMA_VERSION:
                conn.execute(self._schema.delete())
                conn.execute(self._schema.insert().values(version=SCHEMA_VERSION))
        return SCHEMA_VERSION

    # -- writing -----------------------------------------------------------------------------

    def store(self, campaign: Mapping[str, Any], speeds: list[Mapping[str, Any]]) -> str:
        """Store one campaign; returns "stored", "replaced" (its line speeds were
        different) or "unchanged"."""
        sa = self._sa
        values = {k: campaign[k] for k in CAMPAIGN_FIELDS}
        values["feedback_read"] = campaign.get("feedback_read")
        values["versions"] = json.dumps(values["versions"], sort_keys=True)
        rows = [_speed_values(s, i) for i, s in enumerate(speeds, start=1)]
        for _attempt in range(3):
            try:
                with self._begin() as conn:
                    c = self._campaigns
                    found = conn.execute(sa.select(c.c.seq).where(c.c.uid == values["uid"])).first()
                    if found is None:
                        seq = conn.execute(c.insert().values(**values)).inserted_primary_key[0]
                        self._insert_speeds(conn, seq, rows)
                        return "stored"
                    seq = found[0]
                    if self._speed_rows(conn, [seq]).get(seq, []) == [_read_speed(r) for r in rows]:
                        conn.execute(c.update().where(c.c.seq == seq).values(**values))
                        return "unchanged"
                    conn.execute(self._speeds.delete().where(self._speeds.c.campaign_seq == seq))
                    conn.execute(c.update().where(c.c.seq == seq).values(**values))
                    self._insert_speeds(conn, seq, rows)
                    return "replaced"
            except sa.exc.IntegrityError:
                continue  # another writer stored the same uid between our select and insert
        raise HistoryError(f"history {shown(self.url)}: campaign {values['uid']} kept conflicting")

    def _insert_speeds(self, conn: Any, seq: int, rows: list[dict[str, Any]]) -> None:
        if rows:
            conn.execute(self._speeds.insert(), [{"campaign_seq": seq, **r} for r in rows])

    def mark_baseline(self, drive_id: str, uid: str, marked_utc: str) -> None:
        b = self._baselines
        with self._begin() as conn:
            conn.execute(b.delete().where(b.c.drive_id == drive_id))
            conn.execute(b.insert().values(drive_id=drive_id, campaign_uid=uid,
                                           marked_utc=marked_utc))  # fmt: skip

    # -- reading -----------------------------------------------------------------------------

    def drives(self) -> list[tuple[str, str, int, str]]:
        """(drive id, its latest name, campaigns, latest start) per drive."""
        sa = self._sa
        c = self._campaigns
        with self._begin() as conn:
            rows = conn.execute(
                sa.select(c.c.drive_id, c.c.drive_name, c.c.started_utc).order_by(
                    c.c.started_utc, c.c.seq
                )
            ).all()
        out: dict[str, list[Any]] = {}
        for drive_id, name, started in rows:
            entry = out.setdefault(drive_id, [drive_id, name, 0, started])
            entry[1], entry[2], entry[3] = name, entry[2] + 1, started
        return [tuple(v) for v in out.values()]  # type: ignore[misc]

    def campaigns(
        self, drive_id: str | None = None, *, uid: str | None = None
    ) -> list[StoredCampaign]:
        """Oldest first, with their line speeds."""
        sa = self._sa
        c, b = self._campaigns, self._baselines
        query = sa.select(c).order_by(c.c.started_utc, c.c.seq)
        if drive_id is not None:
            query = query.where(c.c.drive_id == drive_id)
        if uid is not None:
            query = query.where(c.c.uid == uid)
        with self._begin() as conn:
            found = conn.execute(query).mappings().all()
            speeds = self._speed_rows(conn, [r["seq"] for r in found])
            marks = {r.drive_id: r.campaign_uid for r in conn.execute(sa.select(b)).all()}
        return [
            StoredCampaign(
                **{k: r[k] for k in ("seq", *CAMPAIGN_FIELDS) if k != "versions"},
                versions=json.loads(r["versions"]),
                speeds=tuple(speeds.get(r["seq"], [])),
                baseline=marks.get(r["drive_id"]) == r["uid"],
                feedback_read=r["feedback_read"],
            )
            for r in found
        ]

    def _speed_rows(self, conn: Any, seqs: list[int]) -> dict[int, list[dict[str, Any]]]:
        sa = self._sa
        s = self._speeds
        out: dict[int, list[dict[str, Any]]] = {}
        if not seqs:
            return out
        query = sa.select(s).where(s.c.campaign_seq.in_(seqs)).order_by(s.c.run)
        for row in conn.execute(query).mappings():
            out.setdefault(row["campaign_seq"], []).append(_read_speed(row))
        return out


def _speed_values(row: Mapping[str, Any], run: int) -> dict[str, Any]:
    values = {"run": int(row.get("run") or run), "line_speed_m_min": float(row["line_speed_m_min"])}
    for name in SPEED_FIELDS:
        value = row.get(name)
        values[name] = "" if value is None and name in ("status", "reason") else value
    values["a"] = json.dumps(list(row["a"])) if row.get("a") is not None else None
    return values


def _read_speed(row: Mapping[str, Any]) -> dict[str, Any]:
    out = {"run": int(row["run"]), "line_speed_m_min": float(row["line_speed_m_min"])}
    for name in SPEED_FIELDS:
        value = row[name]
        if name in ("rate_limited", "usable") and value is not None:
            value = bool(value)
        out[name] = value
    a = row["a"]
    out["a"] = tuple(json.loads(a)) if isinstance(a, str) else a
    return out


def _reason(exc: Exception) -> str:
    """The driver's own message, first line, without SQLAlchemy's SQL and links."""
    orig = getattr(exc, "orig", None) or exc
    text = " ".join(str(orig).split())
    return text.split(" [SQL:")[0].split(" (Background on this error")[0][:300]
