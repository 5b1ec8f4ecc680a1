"""league_db fixtures: a service subprocess on a free loopback port, and a real PostgreSQL."""

import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServiceProcess:
    """`pounce service league-db` as a child process, started and restarted by the test."""

    def __init__(self, tmp: pathlib.Path, db_url: str):
        self.tmp = tmp
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.profile = tmp / "profile.toml"
        self.profile.write_text(
            f'[run]\nname = "t"\n[league_db]\ndb_url = "{db_url}"\nblob_dir = "{tmp / "blobs"}"\n'
            f'endpoint = "{self.endpoint}"\n'
        )
        self.proc = None
        self.log = open(tmp / "league_db.log", "ab")

    def start(self, timeout_s: float = 30.0):
        ready = self.tmp / "ready"
        ready.unlink(missing_ok=True)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "service", "league-db", "--config", str(self.profile),
             "--ready-file", str(ready)],
            cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout_s
        while not ready.exists():
            if self.proc.poll() is not None:
                raise RuntimeError(f"league_db exited with {self.proc.returncode}: see {self.tmp / 'league_db.log'}")
            if time.monotonic() > deadline:
                raise TimeoutError("league_db did not become ready")
            time.sleep(0.05)
        return self

    def kill9(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


class Postgres:
    """A throwaway PostgreSQL 15 cluster, run as the postgres user (initdb refuses root)."""

    def __init__(self, tmp: pathlib.Path):
        bins = sorted(pathlib.Path("/usr/lib/postgresql").glob("*/bin/initdb"))
        if not bins:
            raise RuntimeError("PostgreSQL server binaries not found: tests/run installs Debian's postgresql")
        self.bin = bins[-1].parent
        self.dir = tmp / "pgdata"
        self.port = free_port()
        self.dir.mkdir()
        as_postgres = os.geteuid() == 0
        if as_postgres:
            shutil.chown(tmp, "postgres")
            shutil.chown(self.dir, "postgres")
        self.prefix = ["runuser", "-u", "postgres", "--"] if as_postgres else []
        subprocess.run(self.prefix + [str(self.bin / "initdb"), "-D", str(self.dir), "-A", "trust", "-U", "postgres"],
                       check=True, capture_output=True)
        subprocess.run(
            self.prefix + [str(self.bin / "pg_ctl"), "-D", str(self.dir), "-l", str(tmp / "pg.log"), "-w", "-o",
                           f"-p {self.port} -k {tmp} -c listen_addresses=127.0.0.1 -c fsync=on", "start"],
            check=True, capture_output=True,
        )
        self.counter = 0

    def new_database(self) -> str:
        self.counter += 1
        name = f"league{self.counter}"
        subprocess.run(["psql", "-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres", "-c",
                        f"CREATE DATABASE {name}"], check=True, capture_output=True)
        return f"postgresql://postgres@127.0.0.1:{self.port}/{name}"

    def stop(self):
        subprocess.run(self.prefix + [str(self.bin / "pg_ctl"), "-D", str(self.dir), "-m", "fast", "stop"],
                       capture_output=True)


@pytest.fixture(scope="session")
def postgres():
    # Directly under /tmp: pytest's own tmp tree is root-only (0700), which the postgres user
    # cannot enter.
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="pounce-pg-"))
    pg = Postgres(tmp)
    yield pg
    pg.stop()
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'league.sqlite'}"
    return request.getfixturevalue("postgres").new_database()


@pytest.fixture
def service(tmp_path, db_url):
    svc = ServiceProcess(tmp_path, db_url).start()
    yield svc
    svc.stop()
