"""league_db throughput: acknowledged results per second, and standings latency at 1000 x 1000.

    .venv/bin/python benchmarks/league_db.py [--writers 4] [--seconds 10] [--checkpoints 1000]

1. Ingestion: a real `pounce service league-db` (SQLite WAL, synchronous=FULL) and `--writers`
   client processes, each reporting batches of `--batch` results as fast as acknowledgements
   come back. Counts only acknowledged results.
2. Standings: a database with `--checkpoints` predator and as many prey checkpoints and one
   result for every predator x prey cell (1e6 results at 1000), filled through the store's own
   ingestion; then the median latency of `standings` through the service (Zenoh round trip)
   and straight from the store.
"""

from __future__ import annotations

import argparse
import multiprocessing
import pathlib
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.common.league_client import LeagueClient  # noqa: E402
from services.common.zenoh_session import ZenohConfig, open_session  # noqa: E402
from services.league_db.store import LeagueStore  # noqa: E402
from tests.league_db.conftest import ServiceProcess  # noqa: E402
from tests.league_db.writer import result  # noqa: E402


def _writer(endpoint, pred, prey, prefix, batch, seconds, out):
    session = open_session(ZenohConfig(connect=(endpoint,)))
    client = LeagueClient(session, "t", timeout_s=30)
    start, sent, b = time.monotonic(), 0, 0
    while time.monotonic() - start < seconds:
        client.report_results([result(f"{prefix}-{b}-{k}", pred, prey, k) for k in range(batch)])
        sent += batch
        b += 1
    out.put(sent)
    session.close()


def ingestion(writers: int, batch: int, seconds: float) -> float:
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="pounce-bench-"))
    service = ServiceProcess(tmp, f"sqlite:///{tmp / 'league.sqlite'}").start()
    try:
        session = open_session(ZenohConfig(connect=(service.endpoint,)))
        client = LeagueClient(session, "t")
        pred = client.register_checkpoint("predator", 1, 1, b"p" * 100)["id"]
        prey = client.register_checkpoint("prey", 1, 1, b"q" * 100)["id"]
        session.close()
        ctx = multiprocessing.get_context("spawn")
        out = ctx.Queue()
        procs = [ctx.Process(target=_writer, args=(service.endpoint, pred, prey, f"w{w}", batch, seconds, out))
                 for w in range(writers)]
        start = time.monotonic()
        for p in procs:
            p.start()
        total = sum(out.get(timeout=seconds + 120) for _ in procs)
        elapsed = time.monotonic() - start
        for p in procs:
            p.join()
        return total / elapsed
    finally:
        service.stop()


def standings_latency(n: int, repeats: int = 20) -> tuple[float, float, float]:
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="pounce-bench-"))
    url = f"sqlite:///{tmp / 'league.sqlite'}"
    store = LeagueStore(url, str(tmp / "blobs"))
    t0 = time.monotonic()
    with store.transaction():
        preds = [store.register_checkpoint("t", {"role": "predator", "learner_step": i, "env_steps": i,
                                                 "blob": f"p{i}".encode()})["id"] for i in range(n)]
        preys = [store.register_checkpoint("t", {"role": "prey", "learner_step": i, "env_steps": i,
                                                 "blob": f"q{i}".encode()})["id"] for i in range(n)]
    for i, pred in enumerate(preds):
        with store.transaction():
            store.report_results("t", {"results": [result(f"r{i}-{j}", pred, prey, i + j) for j, prey in enumerate(preys)]})
        if (i + 1) % max(1, n // 10) == 0:
            print(f"  filled {i + 1}/{n} predator rows ({time.monotonic() - t0:.0f} s)", file=sys.stderr, flush=True)
    fill_s = time.monotonic() - t0
    direct = []
    for _ in range(repeats):
        t = time.perf_counter()
        rows = store.standings("t")
        direct.append(time.perf_counter() - t)
    assert len(rows) == 2 * n
    store.close()
    service = ServiceProcess(tmp, url).start()
    try:
        session = open_session(ZenohConfig(connect=(service.endpoint,)))
        client = LeagueClient(session, "t")
        client.standings()  # warm
        remote = []
        for _ in range(repeats):
            t = time.perf_counter()
            client.standings()
            remote.append(time.perf_counter() - t)
        session.close()
    finally:
        service.stop()
    return statistics.median(direct), statistics.median(remote), fill_s


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writers", type=int, default=4)
    parser.add_argument("--batch", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--checkpoints", type=int, default=1000)
    args = parser.parse_args(argv)
    rate = ingestion(args.writers, args.batch, args.seconds)
    print(f"ingestion: {rate:.0f} acknowledged results/s ({args.writers} writers, batches of {args.batch})", flush=True)
    direct, remote, fill = standings_latency(args.checkpoints)
    n = args.checkpoints
    print(f"standings {n} x {n} ({n * n} results, filled in {fill:.0f} s): "
          f"{direct * 1e3:.1f} ms from the store, {remote * 1e3:.1f} ms through the service (median)", flush=True)


if __name__ == "__main__":
    main()
