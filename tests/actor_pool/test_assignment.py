"""Which learning role a worker asks matchmaking for: the roles take turns, and worker i starts at
role i, so that two workers on league assignments (each of which feeds one learner only) feed
both learners instead of starving one for a whole assignment."""

import threading

from services.actor_pool.service import ActorPoolConfig, ActorPoolFile, Worker
from services.common import keys
from services.common.config import RunSection


class NobodyAnswers:
    """A Zenoh session whose queries reach no evaluator; it keeps the keys asked."""

    def __init__(self):
        self.asked = []

    def get(self, key, payload=None, timeout=None):
        self.asked.append(key)
        return iter(())


def test_workers_start_their_turns_at_different_roles():
    file = ActorPoolFile(run=RunSection(name="t"), actor_pool=ActorPoolConfig(num_envs=1, match_retry_s=0.0))
    asked = {}
    for index in (0, 1):
        worker, session = Worker(file, index, threading.Event()), NobodyAnswers()
        for _ in range(4):
            assert not worker.next_assignment(session, league=None).frozen_id  # no reply: same-era
        asked[index] = session.asked
        assert worker.counters["match_fallbacks"] == 4
    predator, prey = keys.match("t", "predator"), keys.match("t", "prey")
    assert asked[0] == [predator, prey, predator, prey]
    assert asked[1] == [prey, predator, prey, predator]
