"""The worker's hand-off to its sender thread (services/actor_pool/service.py): bounded, and a dead
sender stops the worker instead of letting rollouts pile up unsent."""

import queue
import threading

import pytest

from services.actor_pool.service import Worker


def test_the_hand_off_is_bounded_and_a_dead_sender_raises():
    outbox = queue.Queue(maxsize=1)
    alive = threading.Event()
    sender = threading.Thread(target=alive.wait, daemon=True)
    sender.start()
    assert Worker._hand_off(outbox, "rollout 1", sender)
    assert not Worker._hand_off(outbox, "rollout 2", sender)  # full: the loop waits and tries again
    assert outbox.get_nowait() == "rollout 1" and outbox.empty()
    alive.set()
    sender.join(timeout=10)
    with pytest.raises(RuntimeError, match="sender thread died"):
        Worker._hand_off(outbox, "rollout 3", sender)
    assert outbox.empty()
