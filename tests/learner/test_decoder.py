"""The learner's decoder thread (services/learner/service.py): messages are decoded off the
update loop, bad ones are counted and skipped, an unexpected exception on one message does not
end the thread, and the policy lag is taken when the update loop admits a trajectory."""

import queue
import threading

import numpy as np

from services.common import wire
from services.learner.service import Learner, load_learner_file
from sim import compact


class ListInbox:
    """BoundedInbox's get() over a fixed list; None once it is empty (as after a timeout)."""

    def __init__(self, items):
        self.items = list(items)

    def get(self, timeout):
        return self.items.pop(0) if self.items else None


def _payload(learner, param_version, T=4, B=3):
    rng = np.random.default_rng(param_version)
    F, H = learner.layout.num_features, learner.layout.history_len
    arrays = {
        "features": rng.normal(size=(T, B, F)).astype(np.float16),
        "history0": rng.normal(size=(B, H - 1, 33)).astype(np.float16),
        "action": rng.normal(size=(T, B, 12)).astype(np.float16), "log_prob": rng.normal(size=(T, B)).astype(np.float32),
        "reward": rng.normal(size=(T, B, 3)).astype(np.float16), "flags": np.zeros((T, B), np.uint8),
        "bootstrap_features": rng.normal(size=(B, F)).astype(np.float16),
        "truncated_index": np.array([1], np.int32), "truncated_features": rng.normal(size=(1, F)).astype(np.float16),
    }
    return wire.encode(wire.Message("trajectory", "prey", arrays, param_version=param_version, actor_id="a"))


def test_the_decoder_skips_bad_messages_survives_a_bug_and_the_lag_is_taken_on_admission(tmp_path):
    learner = Learner(load_learner_file(None, {"learner.max_truncated": 8,
                                               "learner.checkpoint_dir": str(tmp_path / "ckpt")}), "prey")
    good, later, buggy = _payload(learner, 3), _payload(learner, 5), _payload(learner, 4)
    decode = learner.decode

    def decode_with_a_bug(key, payload):
        if payload is buggy:
            raise KeyError("a bug's exception, not bad input")
        return decode(key, payload)

    learner.decode = decode_with_a_bug
    inbox = ListInbox([("k", b"not a message"), ("k", good), ("k", buggy), ("k", good[:-10]), ("k", later)])
    decoded = queue.Queue(maxsize=1)  # smaller than the inbox: the decoder waits on the loop
    thread = threading.Thread(target=learner._decode_loop, args=(inbox, decoded), daemon=True)
    thread.start()
    first = decoded.get(timeout=30)
    second = decoded.get(timeout=30)
    learner.stop.set()
    thread.join(timeout=10)
    assert not thread.is_alive()

    assert [first[1], second[1]] == [3, 5]  # the behaviour versions of the two good messages
    assert isinstance(first[0][0], compact.CompactTrajectory) and first[0][1] is None
    rejected = learner.rejected.snapshot()
    assert rejected.get("bad_magic") == 1 and rejected.get("decode_error") == 1 and sum(rejected.values()) == 3
    # The lag is the version the update loop is at minus the behaviour version, taken then.
    assert learner.admit(*first, version=5)[1] == 2
    assert learner.admit(*second, version=5)[1] == 0
    assert learner.admit(*first, version=3 + learner.cfg.max_policy_lag + 1) is None
    assert learner.counters["dropped_stale"] == 1
    assert learner.status()["median_policy_lag"] == 2
