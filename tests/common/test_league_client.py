"""The league client treats an error reply that is not league_db's (Zenoh's own "Timeout") as
no answer, and an unreadable ok reply as a LeagueError: never an unhandled decode error. Status
replies use the same versioned codec, and one bad status reply hides no other."""

import pytest

from services.common import keys
from services.common.league_client import LeagueClient, LeagueError, LeagueUnavailable
from services.common.zenoh_session import ZenohConfig, open_session
from tests.league_db.conftest import free_port


@pytest.fixture()
def session():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohConfig(mode="router", connect=(), listen=(endpoint,)))
    s = open_session(ZenohConfig(connect=(endpoint,)))
    yield s
    s.close()
    router.close()


def test_a_foreign_error_reply_reads_as_no_answer(session):
    q = session.declare_queryable(keys.league("r", "checkpoints"), lambda query: query.reply_err(b"Timeout"))
    try:
        with pytest.raises(LeagueUnavailable):
            LeagueClient(session, "r", timeout_s=1.0).checkpoints()
    finally:
        q.undeclare()


def test_an_unreadable_ok_reply_is_a_league_error(session):
    q = session.declare_queryable(keys.league("r", "matrix"),
                                  lambda query: query.reply(keys.league("r", "matrix"), b"Timeout"))
    try:
        with pytest.raises(LeagueError, match="unreadable"):
            LeagueClient(session, "r", timeout_s=1.0).matrix()
    finally:
        q.undeclare()


def test_status_travels_in_the_versioned_codec_and_a_bad_reply_hides_no_other(session):
    import msgpack

    from services.common import codec
    from services.common.plumbing import declare_status, query_status

    good = declare_status(session, keys.status("r", "learner", "a"), lambda: {"service": "learner", "n": 3})
    broken = declare_status(session, keys.status("r", "actor", "b"), lambda: 1 / 0)  # its status() raises
    foreign = session.declare_queryable(keys.status("r", "actor", "c"),
                                        lambda q: q.reply(keys.status("r", "actor", "c"), b'{"json": 1}'))
    old = session.declare_queryable(keys.status("r", "actor", "d"),  # another schema version
                                    lambda q: q.reply(keys.status("r", "actor", "d"),
                                                      msgpack.packb({"v": codec.SCHEMA_VERSION + 1, "ok": True,
                                                                     "result": {"service": "actor"}})))
    try:
        assert query_status(session, keys.status_any("r"), timeout_s=1.0) == [{"service": "learner", "n": 3}]
        (reply,) = [r for r in session.get(keys.status("r", "learner", "a"), timeout=1.0) if r.ok is not None]
        assert codec.decode(reply.ok.payload.to_bytes())["result"] == {"service": "learner", "n": 3}
    finally:
        for q in (good, broken, foreign, old):
            q.undeclare()
