"""The learner's decoder thread (services/learner/service.py): messages are decoded off the
update loop, bad ones are counted and skipped, an unexpected exception on one message does not
end the thread, batches are joined and on the card before the update loop takes them, and the
policy lag is taken when the update loop takes a batch."""

import queue
import threading

import jax
import numpy as np
import pytest

from services.common import wire
from services.common.metrics_log import read_jsonl
from services.learner.service import Learner, UpdateLog, load_learner_file
from sim import compact


class ListInbox:
    """BoundedInbox's get() over a fixed list; None once it is empty (as after a timeout)."""

    def __init__(self, items):
        self.items = list(items)
        self.dropped = 0  # drop_oldest's count, as BoundedInbox keeps it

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


def _learner(tmp_path, per_update=1):
    return Learner(load_learner_file(None, {"learner.max_truncated": 8, "learner.trajectories_per_update": per_update,
                                            "learner.checkpoint_dir": str(tmp_path / "ckpt")}), "prey")


def _run_decoder(learner, inbox, count):
    """Starts the decoder thread, takes `count` batches from it, stops it."""
    batches = queue.Queue(maxsize=1)  # smaller than the inbox: the decoder waits on the loop
    thread = threading.Thread(target=learner._decode_loop, args=(inbox, batches), daemon=True)
    thread.start()
    got = [batches.get(timeout=60) for _ in range(count)]
    learner.stop.set()
    thread.join(timeout=10)
    assert not thread.is_alive()
    learner.stop.clear()
    return got


def test_the_decoder_skips_bad_messages_survives_a_bug_and_the_lag_is_taken_when_the_update_takes_it(tmp_path):
    learner = _learner(tmp_path)
    good, later, buggy = _payload(learner, 3), _payload(learner, 5), _payload(learner, 4)
    decode = learner.decode

    def decode_with_a_bug(key, payload):
        if payload is buggy:
            raise KeyError("a bug's exception, not bad input")
        return decode(key, payload)

    learner.decode = decode_with_a_bug
    inbox = ListInbox([("k", b"not a message"), ("k", good), ("k", buggy), ("k", good[:-10]), ("k", later)])
    first, second = _run_decoder(learner, inbox, 2)

    assert [[v for _, v in b.items] for b in (first, second)] == [[3], [5]]  # the two good messages' versions
    batch, vision = first.placed
    assert isinstance(batch, compact.CompactTrajectory) and vision is None
    assert isinstance(batch.features, jax.Array)  # already on the card: the update does not wait for the copy
    np.testing.assert_array_equal(np.asarray(batch.features), np.asarray(first.items[0][0][0].features))
    rejected = learner.rejected.snapshot()
    assert rejected.get("bad_magic") == 1 and rejected.get("decode_error") == 1 and sum(rejected.values()) == 3
    # The lag is the version the update loop is at minus the behaviour version, taken then.
    assert learner.take(first, version=5) is first.placed
    assert learner.take(second, version=5) is second.placed
    assert learner.status()["median_policy_lag"] == 2 and learner.counters["trajectories"] == 2
    assert learner.take(first, version=3 + learner.cfg.max_policy_lag + 1) is None
    assert learner.counters["dropped_stale"] == 1 and learner.counters["trajectories"] == 2


def test_a_stale_trajectory_in_a_batch_hands_the_fresh_one_back_to_be_joined_with_the_next(tmp_path):
    learner = _learner(tmp_path, per_update=2)
    stale, fresh, newer, newest = (_payload(learner, v, B=2 + i) for i, v in enumerate((1, 6, 7, 8)))
    (batch,) = _run_decoder(learner, ListInbox([("k", stale), ("k", fresh)]), 1)
    assert [v for _, v in batch.items] == [1, 6] and batch.placed[0].log_prob.shape == (4, 2 + 3)
    assert learner.take(batch, version=7) is None  # 7 - 1 > max_policy_lag
    assert learner.counters["dropped_stale"] == 1 and learner.counters["trajectories"] == 0
    assert [v for _, v in learner.returned] == [6]
    # The next batch joins the handed-back trajectory with the next message; the one after it waits.
    (joined,) = _run_decoder(learner, ListInbox([("k", newer), ("k", newest)]), 1)
    assert [v for _, v in joined.items] == [6, 7] and joined.placed[0].log_prob.shape == (4, 3 + 4)
    assert not learner.returned
    assert learner.take(joined, version=7) is joined.placed
    assert learner.counters["trajectories"] == 2 and sorted(learner.lags) == [0, 1]


def test_trajectories_that_cannot_be_joined_are_counted_and_the_decoder_goes_on(tmp_path):
    learner = _learner(tmp_path, per_update=2)
    short = _payload(learner, 1, T=3)  # another horizon than the others: no batch can hold both
    inbox = ListInbox([("k", short), ("k", _payload(learner, 2)), ("k", _payload(learner, 3)),
                       ("k", _payload(learner, 4))])
    (batch,) = _run_decoder(learner, inbox, 1)
    assert [v for _, v in batch.items] == [3, 4]
    assert learner.rejected.snapshot() == {"join_error": 1}


def test_a_decoder_that_ended_on_stop_is_a_stop_and_one_that_died_is_an_error(tmp_path):
    learner = _learner(tmp_path)
    ended = threading.Thread(target=lambda: None)
    ended.start()
    ended.join()
    batches = queue.Queue(maxsize=1)
    try:
        learner._next_batch(batches, ended)
    except RuntimeError as err:
        assert "decoder thread died" in str(err)
    else:
        raise AssertionError("a dead decoder while running went unnoticed")
    learner.stop.set()  # SIGTERM: the decoder saw it first and ended
    assert learner._next_batch(batches, ended) is None
    batches.put("ready")
    assert learner._next_batch(batches, ended) == "ready"
    assert learner.counters["wait_s"] >= 1.0  # the two empty waits of 0.5 s


def test_rollout_stats_in_the_meta_reach_the_learners_curves_and_bad_ones_are_counted(tmp_path):
    learner = _learner(tmp_path)
    stats = {"episodes/caught": 2.0, "episodes/timeout": 1.0, "episodes/safe_zone": 0.0, "episodes/pred_fell": 1.0,
             "episodes/prey_fell": 0.0, "cap/steps": 12.0, "planar_speed/prey": 0.5}

    def with_meta(meta, version):
        msg = wire.decode(_payload(learner, version))
        return wire.encode(wire.Message("trajectory", "prey", msg.arrays, param_version=version, actor_id="a", meta=meta))

    good = learner.decode("k", with_meta({"rollout_stats": stats}, 1))
    assert good[0][2] == stats
    bad = learner.decode("k", with_meta({"rollout_stats": {"planar_speed/prey": float("nan")}}, 2))
    assert bad[0][2] == {} and learner.rejected.snapshot() == {"bad_rollout_stats": 1}
    assert learner.decode("k", with_meta({}, 3))[0][2] == {}  # an actor that sends none
    assert good[0][3] == "same_era"  # no assignment: the live opponent
    assert learner.decode("k", with_meta({"assignment": "pfsp"}, 4))[0][3] == "league"
    assert learner.decode("k", with_meta({"assignment": "same_era"}, 5))[0][3] == "same_era"

    log = UpdateLog("prey", str(tmp_path / "m" / "metrics.jsonl"), str(tmp_path / "tb"))
    log.add({"ppo/action_std": 1.0, "loss/value": 2.0}, [stats, {}], [1, 3], steps=12)
    log.add({"ppo/action_std": 2.0, "loss/value": 4.0}, [dict(stats, **{"planar_speed/prey": 1.5})], [2], steps=12)
    log.write(update_step=7, version=9, env_steps=24, counters={"dropped_stale": 1})
    log.close()
    (row,) = read_jsonl(tmp_path / "m" / "metrics.jsonl")
    assert row["prey/ppo/action_std"] == 1.5 and row["prey/loss/value"] == 3.0
    assert row["episodes/caught"] == 4.0 and row["planar_speed/prey"] == 1.0  # counts add, others average
    assert row["prey_win_rate"] == 2 / 6 and row["locomotion_failure_rate"] == 2 / 8
    assert row["policy_lag/median"] == 2 and row["policy_lag/max"] == 3
    assert row["rollouts"] == 2 and row["rollouts_without_stats"] == 1 and row["iteration"] == 7
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp_path / "tb").iterdir())
    assert row["vs_same_era/episodes/caught"] == 4.0 and row["vs_same_era/rollouts"] == 2  # no groups: same-era
    assert not any(k.startswith("vs_league/") for k in row)


def test_the_curves_keep_same_era_and_league_rollouts_apart(tmp_path):
    def stats(caught, timeout, speed):
        return {"episodes/caught": caught, "episodes/timeout": timeout, "episodes/safe_zone": 0.0,
                "episodes/pred_fell": 0.0, "episodes/prey_fell": 1.0, "planar_speed/prey": speed,
                "reward/prey/alive": 0.1}

    log = UpdateLog("prey", str(tmp_path / "metrics.jsonl"), None)
    log.add({"loss/value": 1.0}, [stats(1.0, 3.0, 2.0), stats(4.0, 0.0, 0.5)], [0, 0], steps=8,
            groups=["same_era", "league"])
    log.add({"loss/value": 1.0}, [stats(1.0, 1.0, 1.0)], [0], steps=4, groups=["league"])
    log.write(update_step=2, version=2, env_steps=12, counters={})
    log.close()
    (row,) = read_jsonl(tmp_path / "metrics.jsonl")
    assert row["prey_win_rate"] == 4 / 10 and row["rollouts"] == 3  # the headline pools both
    assert row["vs_same_era/prey_win_rate"] == 3 / 4 and row["vs_same_era/rollouts"] == 1
    assert row["vs_league/prey_win_rate"] == 1 / 6 and row["vs_league/rollouts"] == 2
    assert row["vs_league/episodes/caught"] == 5.0 and row["vs_league/planar_speed/prey"] == 0.75
    assert row["vs_league/locomotion_failure_rate"] == 2 / 8
    assert "vs_league/reward/prey/alive" not in row  # outcomes and speeds only


def _loop_with_outcomes(tmp_path, rejected, in_a_row_limit=20):
    """Runs the update loop over len(rejected) real batches with `step` replaced by one that
    returns the state as it came and `ppo/rejected_non_finite` from `rejected`, as ppo.update
    does for an update that left NaN. -> (learner, published messages, metrics rows)."""
    metrics_path = tmp_path / "metrics.jsonl"
    learner = Learner(load_learner_file(None, {
        "learner.max_truncated": 8, "learner.checkpoint_dir": str(tmp_path / "ckpt"),
        "learner.metrics_path": str(metrics_path), "learner.tensorboard_dir": "",
        "learner.max_rejected_updates_in_a_row": in_a_row_limit}), "prey")
    got = _run_decoder(learner, ListInbox([("k", _payload(learner, 1)) for _ in rejected]), len(rejected))
    state, served = learner.resume()
    outcomes = iter(rejected)
    learner.step = lambda s, placed: (s, {"ppo/rejected_non_finite": next(outcomes), "ppo/approx_kl": 0.01,
                                          "loss/value": 1.0})
    batches, published = queue.Queue(), []
    for batch in got:
        batches.put(batch)
    batches.put(None)  # then the loop stops (below) rather than wait on an idle decoder
    waiting = threading.Event()
    decoder = threading.Thread(target=waiting.wait, daemon=True)
    decoder.start()

    def next_batch(queue_, _decoder):
        item = queue_.get_nowait()
        if item is None:
            learner.stop.set()
        return item

    learner._next_batch = next_batch
    try:
        learner._update_loop(state, served, batches, decoder, None, published.append)
    finally:
        waiting.set()
    return learner, published, read_jsonl(metrics_path) if metrics_path.exists() else []


def test_an_update_that_left_nan_publishes_nothing_and_is_counted(tmp_path):
    learner, published, rows = _loop_with_outcomes(tmp_path, [0.0, 1.0, 1.0, 0.0])
    assert len(published) == 2  # the two good updates' params, none for the dropped ones
    assert learner.counters["updates"] == 2 and learner.counters["updates_rejected_non_finite"] == 2
    assert learner.counters["version"] == 3  # 1, then one version per published update
    assert [r["updates_rejected_non_finite"] for r in rows] == [0, 2]


def test_updates_that_keep_leaving_nan_stop_the_learner_loudly(tmp_path):
    with pytest.raises(RuntimeError, match="3 updates in a row left NaN"):
        _loop_with_outcomes(tmp_path, [1.0, 0.0, 1.0, 1.0, 1.0], in_a_row_limit=3)


def test_a_resume_passes_over_a_checkpoint_holding_nan_and_refuses_when_every_one_does(tmp_path):
    learner = _learner(tmp_path)
    good, _ = learner.initial_state()
    good = good.replace(update_step=good.update_step + 10)
    learner.save(good, 100, None, "")
    poisoned = good.replace(update_step=good.update_step + 10,
                             params=jax.tree_util.tree_map(lambda x: x * np.nan, good.params))
    learner.save(poisoned, 200, None, "")

    state, metadata = _learner(tmp_path).initial_state()  # a restart
    assert int(state.update_step) == 10 and metadata["env_steps"] == 100
    ckpt = tmp_path / "ckpt"
    assert sorted(p.name for p in ckpt.glob("step-*")) == [  # the NaN one kept, out of the resume glob
        "step-0000000010.ckpt", "step-0000000010.ckpt.sha256",
        "step-0000000020.ckpt.non_finite", "step-0000000020.ckpt.sha256.non_finite"]

    (ckpt / "step-0000000010.ckpt").unlink()
    (ckpt / "step-0000000010.ckpt.sha256").unlink()
    learner.save(poisoned, 200, None, "")
    again = _learner(tmp_path)
    with pytest.raises(RuntimeError, match="every checkpoint .* holds NaN or inf"):
        again.initial_state()
    assert again.counters["resume_skipped_non_finite"] == 1


def test_the_update_compiled_ahead_on_zeros_is_the_one_the_first_real_batch_runs(tmp_path):
    # Two actors' 4 x 3 trajectories a batch, as deploy's compile_ahead_for says: the zeros'
    # shapes, dtypes and placement are the wire's, so the real batch finds `step` compiled.
    learner = Learner(load_learner_file(None, {
        "learner.max_truncated": 8, "learner.trajectories_per_update": 2, "learner.compile_ahead_for": [4, 3],
        "ppo.minibatches": 2, "ppo.epochs": 1, "learner.checkpoint_dir": str(tmp_path / "ckpt")}), "prey")
    state, _ = learner.resume()
    assert learner.compile_ahead(state) and learner.step._cache_size() == 1
    (batch,) = _run_decoder(learner, ListInbox([("k", _payload(learner, 1)), ("k", _payload(learner, 2))]), 1)
    new_state, metrics = learner.step(state, learner.take(batch, version=2))
    assert learner.step._cache_size() == 1  # no second compile
    assert np.isfinite(float(metrics["loss/value"])) and int(new_state.ppo.update_step) == 1

    unset = _learner(tmp_path)
    assert not unset.compile_ahead(state) and unset.step._cache_size() == 0
    with pytest.raises(ValueError, match=r"compile_ahead_for must be \[horizon, num_envs\]"):
        load_learner_file(None, {"learner.compile_ahead_for": [32]})
