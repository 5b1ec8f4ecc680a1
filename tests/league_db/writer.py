"""A writer process for the league_db tests: reports results, logs each acknowledged batch.

    python -m tests.league_db.writer ENDPOINT RUN PRED_CKPT PREY_CKPT PREFIX BATCHES BATCH_SIZE ACK_FILE [--retry-each]

Every batch is sent (twice with --retry-each, as a client whose reply was lost would), and its
result ids are appended to ACK_FILE only after league_db acknowledged them.
"""

import sys

from services.common.league_client import LeagueClient
from services.common.zenoh_session import ZenohConfig, open_session


def result(result_id, pred, prey, i):
    caught = i % 3
    timeout = 1
    return {
        "result_id": result_id, "predator_ckpt": pred, "prey_ckpt": prey, "caught": caught, "safe_zone": 0,
        "timeout": timeout, "pred_fell": 0, "prey_fell": 0, "episodes": caught + timeout,
        "source": "training", "sim_version": "test", "seeds": [i],
    }


def main(argv):
    endpoint, run, pred, prey, prefix, batches, batch_size, ack_file = argv[:8]
    retry_each = "--retry-each" in argv
    session = open_session(ZenohConfig(connect=(endpoint,)))
    client = LeagueClient(session, run, timeout_s=60.0)
    with open(ack_file, "a") as ack:
        for b in range(int(batches)):
            rows = [result(f"{prefix}-{b}-{k}", pred, prey, b * int(batch_size) + k) for k in range(int(batch_size))]
            client.report_results(rows)
            if retry_each:
                again = client.report_results(rows)
                assert again["accepted"] == 0, again
            ack.write("".join(r["result_id"] + "\n" for r in rows))
            ack.flush()
    session.close()


if __name__ == "__main__":
    main(sys.argv[1:])


def stored_result_ids(store, run: str) -> set[str]:
    """Every result id the store holds for `run` (read straight from its table)."""
    return {r[0] for r in store.db.query("SELECT result_id FROM results WHERE run = ?", (run,))}
