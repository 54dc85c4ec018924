"""Where an Optuna study lives: a SQLite file (default), a journal file, or a database server shared by workers;
:func:`make_storage` turns every failure into one :class:`ValueError` that says what to do."""

from __future__ import annotations

import importlib.util
import inspect
import pathlib
import warnings

import optuna
import sqlalchemy
import sqlalchemy.exc
from optuna.storages import BaseStorage, InMemoryStorage, JournalStorage, RDBStorage
from sqlalchemy.engine import URL, make_url

#: Optuna's callback that queues a stale trial again (``RetryHeartbeatStaleTrialCallback``, optuna >= 4.9, else
#: ``RetryFailedTrialCallback``).
RetryStaleTrialCallback = getattr(
    optuna.storages, "RetryHeartbeatStaleTrialCallback", getattr(optuna.storages, "RetryFailedTrialCallback", None)
)

try:  # optuna >= 4
    from optuna.storages.journal import JournalFileBackend
except ImportError:  # pragma: no cover (optuna 3.x)
    from optuna.storages import JournalFileStorage as JournalFileBackend

#: File name of the default SQLite storage (in the working directory or the given folder).
DEFAULT_STORAGE_FILE = "hrlpc_tuning.db"

#: Backend -> ((driver, module), ...) tried in order when the URL names none, and the package to install.
_BACKENDS: dict[str, tuple[tuple[tuple[str, str], ...], str]] = {
    "sqlite": ((("pysqlite", "sqlite3"),), "(part of Python)"),
    "postgresql": ((("psycopg2", "psycopg2"), ("psycopg", "psycopg")), "psycopg2-binary"),
    "mysql": ((("mysqldb", "MySQLdb"), ("pymysql", "pymysql")), "PyMySQL"),
    "mariadb": ((("mysqldb", "MySQLdb"), ("pymysql", "pymysql")), "PyMySQL"),
}
_SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3")
_CHOICES = (
    "Give None (a SQLite file hrlpc_tuning.db), a path ending in .db (SQLite) or .log (an Optuna journal file), "
    "'memory' (in memory, not shared), or a database URL such as sqlite:///tuning.db or "
    "postgresql+psycopg2://user@host:5432/dbname."
)
#: Seconds between the heartbeats of a running trial in a database storage.
DEFAULT_HEARTBEAT_INTERVAL = 60
#: How many times a trial whose worker died is retried.
DEFAULT_MAX_RETRY = 3


def default_storage_url(folder: str | pathlib.Path | None = None) -> str:
    """``sqlite:///<folder>/hrlpc_tuning.db`` (``folder`` created if missing; ``None``: the working directory)."""
    if folder is None:
        return f"sqlite:///{DEFAULT_STORAGE_FILE}"
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{folder / DEFAULT_STORAGE_FILE}"


def _require_folder(path: pathlib.Path, what: str, shown: str) -> None:
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise ValueError(
            f"Cannot use the Optuna storage {shown!r}: the folder {str(parent)!r} of its {what} does not exist. "
            "Create the folder first, or give a path inside an existing one."
        )


def _journal_storage(path: pathlib.Path) -> JournalStorage:
    _require_folder(path, "journal file", str(path))
    if path.is_dir():
        raise ValueError(f"Cannot use {str(path)!r} as an Optuna journal file: it is a folder. Give a file path.")
    try:
        return JournalStorage(JournalFileBackend(str(path)))
    except OSError as e:
        raise ValueError(
            f"Cannot open the Optuna journal file {str(path)!r}: {e.strerror or e}. Check that the folder is "
            "writable, or give another path ending in .log."
        ) from None


def _with_driver(url: URL, shown: str) -> URL:
    """Check the URL's backend and pick an installed driver when the URL names none."""
    backend, _, driver = url.drivername.partition("+")
    if backend == "postgres":
        raise ValueError(
            f"Unknown storage URL scheme 'postgres' in {shown!r}: SQLAlchemy spells it 'postgresql'. "
            f"Use {shown.replace('postgres://', 'postgresql://', 1)!r}."
        )
    if backend not in _BACKENDS:
        raise ValueError(
            f"Unknown storage URL scheme {url.drivername!r} in {shown!r}: Optuna storages here are "
            f"{', '.join(_BACKENDS)} databases or journal files. {_CHOICES}"
        )
    drivers, package = _BACKENDS[backend]
    if driver:
        return url
    for name, module in drivers:
        if importlib.util.find_spec(module) is not None:
            return url.set(drivername=f"{backend}+{name}")
    raise ValueError(
        f"No Python driver for {backend} is installed, so the storage {shown!r} cannot be opened. "
        f"Install one (pip install {package}), or use a SQLite file or a journal file (.log) instead."
    )


#: Key of the PostgreSQL advisory lock that workers hold while Optuna creates or checks its tables.
_SCHEMA_LOCK_KEY = 0x48524C5043  # "HRLPC"


def _heartbeat_kwargs(heartbeat_interval: int | None, grace_period: int | None) -> dict:
    """RDBStorage's heartbeat arguments, with :data:`RetryStaleTrialCallback` to retry a dead worker's trial."""
    if heartbeat_interval is None:
        return {}
    if int(heartbeat_interval) < 1:
        raise ValueError(f"heartbeat_interval must be a whole number of seconds >= 1, got {heartbeat_interval}.")
    if grace_period is not None and int(grace_period) <= int(heartbeat_interval):
        raise ValueError(
            f"grace_period ({grace_period} s) must be longer than heartbeat_interval ({heartbeat_interval} s), or a "
            "live worker's trial could be taken for a dead one."
        )
    # optuna >= 4.9 names the callback heartbeat_stale_trial_callback; older versions failed_trial_callback
    parameters = inspect.signature(RDBStorage.__init__).parameters
    name = (
        "heartbeat_stale_trial_callback" if "heartbeat_stale_trial_callback" in parameters else "failed_trial_callback"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # stable since optuna 2.8
        callback = RetryStaleTrialCallback(max_retry=DEFAULT_MAX_RETRY)
    return {
        "heartbeat_interval": int(heartbeat_interval),
        "grace_period": None if grace_period is None else int(grace_period),
        name: callback,
    }


def _open_rdb(url: str, engine_kwargs: dict, heartbeat: dict) -> RDBStorage:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # "heartbeat_interval is experimental"
        return RDBStorage(url, engine_kwargs=engine_kwargs, **heartbeat)


def _postgres_storage(url: URL, engine_kwargs: dict, heartbeat: dict) -> RDBStorage:
    """Open an RDBStorage on PostgreSQL under an advisory lock (workers racing in ``CREATE TABLE`` would fail)."""
    text = url.render_as_string(hide_password=False)
    engine = sqlalchemy.create_engine(text, **engine_kwargs)
    try:
        with engine.connect() as connection:
            connection.execute(sqlalchemy.text("SELECT pg_advisory_lock(:key)"), {"key": _SCHEMA_LOCK_KEY})
            try:
                return _open_rdb(text, engine_kwargs, heartbeat)
            finally:
                connection.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:key)"), {"key": _SCHEMA_LOCK_KEY})
    finally:
        engine.dispose()


def _rdb_storage(url_text: str, heartbeat: dict) -> RDBStorage:
    try:
        url = make_url(url_text)
    except sqlalchemy.exc.ArgumentError:
        raise ValueError(f"Cannot parse the storage URL {url_text!r}. {_CHOICES}") from None
    shown = url.render_as_string(hide_password=True)
    url = _with_driver(url, shown)
    backend = url.get_backend_name()
    engine_kwargs = {}
    if backend == "sqlite":
        if not url.database or url.database == ":memory:":
            raise ValueError(
                f"The storage URL {shown!r} names no database file: an in-memory SQLite database is not shared and "
                "is lost at the end. Use sqlite:///path/to/file.db, or 'memory' for a throwaway study."
            )
        _require_folder(pathlib.Path(url.database), "database file", shown)
    elif backend == "postgresql":
        # fail within seconds, not minutes, when the server cannot be reached
        engine_kwargs["connect_args"] = {"connect_timeout": 10}
    try:
        if backend == "postgresql":
            return _postgres_storage(url, engine_kwargs, heartbeat)
        return _open_rdb(url.render_as_string(hide_password=False), engine_kwargs, heartbeat)
    except ImportError as e:
        package = e.name if url.drivername != backend and e.name else _BACKENDS[backend][1]  # the driver the URL names
        raise ValueError(
            f"The database driver for {shown!r} ({url.drivername}) cannot be imported. Install it "
            f"(pip install {package}), or use a SQLite file or a journal file (.log) instead."
        ) from None
    except sqlalchemy.exc.SQLAlchemyError as e:
        cause = str(getattr(e, "orig", None) or e).strip().splitlines()
        reason = cause[0] if cause else type(e).__name__
        if backend == "sqlite" and "not a database" in reason:
            hint = "The file exists but is not a SQLite database: give another file name (it is created)."
        elif backend == "sqlite":
            hint = "Check that the file's folder is writable."
        else:
            hint = (
                "Check that the database server is running and reachable at that host and port (start it with your "
                "system's service manager, e.g. `systemctl start postgresql`, or `pg_ctl -D DATADIR start`), that the "
                "user may log in and that the database exists (createdb NAME); or use a SQLite file or a journal file "
                "(.log) instead."
            )
        raise ValueError(f"Cannot open the Optuna storage {shown!r}: {reason}. {hint}") from None


def make_storage(
    storage: str | pathlib.Path | BaseStorage | None = None,
    folder: str | pathlib.Path | None = None,
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
) -> BaseStorage:
    """Open the storage of an Optuna study (details: docs/tuning.md).

    Database storages get Optuna's heartbeat: a dead worker's trial is failed after ``grace_period`` and retried
    (at most :data:`DEFAULT_MAX_RETRY` times); journal and in-memory storages have none.

    :param storage: ``None`` (``hrlpc_tuning.db`` in ``folder``), a ``.log`` journal file, a ``.db`` / ``.sqlite`` /
        ``.sqlite3`` file, ``"memory"``, a database URL (a driver is picked when it names none) or an Optuna storage
        (returned as it is)
    :param folder: folder of the default SQLite file when ``storage`` is ``None``
    :param heartbeat_interval: seconds between heartbeats of a running trial; ``None``: no heartbeat
    :param grace_period: seconds without a heartbeat before a trial is failed; ``None``: twice the interval
    :return: the Optuna storage
    :raises ValueError: for an unknown scheme, a missing driver or folder, or a server that cannot be reached
    """
    if isinstance(storage, BaseStorage):
        return storage
    heartbeat = _heartbeat_kwargs(heartbeat_interval, grace_period)
    if storage is None:
        return _rdb_storage(default_storage_url(folder), heartbeat)
    if not isinstance(storage, (str, pathlib.Path)):
        raise ValueError(f"storage must be None, a path, a URL or an Optuna storage, got {type(storage).__name__}.")
    text = str(storage).strip()
    if not text:
        raise ValueError(f"The storage is an empty string. {_CHOICES}")
    if text == "memory":
        return InMemoryStorage()
    if "://" in text:
        return _rdb_storage(text, heartbeat)
    path = pathlib.Path(text).expanduser()
    if path.suffix == ".log":
        return _journal_storage(path)
    if path.suffix in _SQLITE_SUFFIXES:
        return _rdb_storage(f"sqlite:///{path}", heartbeat)
    raise ValueError(f"Cannot tell what kind of Optuna storage {text!r} is. {_CHOICES}")


__all__ = [
    "DEFAULT_HEARTBEAT_INTERVAL",
    "DEFAULT_MAX_RETRY",
    "DEFAULT_STORAGE_FILE",
    "default_storage_url",
    "make_storage",
]
