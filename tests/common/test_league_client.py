"""The league client treats an error reply that is not league_db's (Zenoh's own "Timeout") as
no answer, and an unreadable ok reply as a LeagueError: never an unhandled decode error."""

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
