import os
import pathlib
import subprocess
import tempfile

import pytest
import torch as th

# Headless pygame for every test (rendering, KeyboardPilot, hrlpc play).
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread per test: the networks here are small, and ``pytest -n 2`` already uses both cores."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


POSTGRES_SCRIPT = pathlib.Path(__file__).resolve().parents[1] / ".ci" / "postgres.sh"
#: Written when a test process started the PostgreSQL server, holding the pid of the run's main process, so that
#: that run's end stops it (and only then; another pytest run at the same time leaves it alone).
POSTGRES_STARTED_FLAG = (
    pathlib.Path(os.environ.get("HRLPC_PG_DIR", os.path.join(tempfile.gettempdir(), "hrlpc_postgres")))
    / "started-by-pytest"
)


@pytest.fixture(scope="session")
def postgres_url():
    """The test server's URL: ``HRLPC_TEST_POSTGRES_URL`` (as .ci/run sets it), or a server started here.

    A server this fixture starts stays up until the whole run ends (:func:`pytest_sessionfinish`): with
    ``pytest -n`` several worker processes share it, and none of them may stop it while another still uses it.
    """
    url = os.environ.get("HRLPC_TEST_POSTGRES_URL")
    if url:
        return url
    started = subprocess.run(["bash", str(POSTGRES_SCRIPT)], capture_output=True, text=True, timeout=120)
    assert started.returncode == 0, f".ci/postgres.sh failed:\n{started.stderr}"
    if "starting PostgreSQL" in started.stderr:
        POSTGRES_STARTED_FLAG.write_text(str(_main_pid()))
    (line,) = [x for x in started.stdout.splitlines() if x.startswith("HRLPC_TEST_POSTGRES_URL=")]
    return line.split("=", 1)[1]


def _main_pid() -> int:
    """The pid of this pytest run's main process: the parent of a pytest-xdist worker, else this process."""
    return os.getppid() if os.environ.get("PYTEST_XDIST_WORKER") else os.getpid()


def pytest_sessionfinish(session):
    """Stop a PostgreSQL server that this run's tests started, once, in the main process after every worker is done."""
    if hasattr(session.config, "workerinput") or not POSTGRES_STARTED_FLAG.exists():
        return
    if POSTGRES_STARTED_FLAG.read_text().strip() != str(os.getpid()):
        return  # another pytest run started it and still uses it
    POSTGRES_STARTED_FLAG.unlink()
    subprocess.run(["bash", str(POSTGRES_SCRIPT), "stop"], capture_output=True, timeout=60)
