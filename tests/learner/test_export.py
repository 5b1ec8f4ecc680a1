"""`pounce export`: the ONNX policy matches the JAX policy's mean action on recorded observations,
and its sidecar states the contract (slots, history, action mapping, checkpoint identity)."""

import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from services import cli
from services.common import checkpoint
from services.common.config import EnvSection, to_mapping
from services.learner import export
from sim.networks import networks_for, update_normalizer


@pytest.fixture(scope="module")
def recorded():
    """A prey checkpoint with non-trivial weights and normaliser, and observations recorded from
    a short random-action rollout of its game."""
    section = EnvSection()
    env = section.make(2)
    key = jax.random.PRNGKey(3)
    state = env.reset(key)
    frames = []
    for t in range(6):
        key, k1, k2 = jax.random.split(key, 3)
        actions = {"predator": jax.random.normal(k1, (2, env.action_size)),
                   "prey": jax.random.normal(k2, (2, env.action_size))}
        state = env.step(state, actions)
        frames.append(np.asarray(state.obs["prey"]["actor"]))
    obs = np.concatenate(frames).astype(np.float32)  # [12, N]
    networks = networks_for(env)
    params = networks.init(jax.random.PRNGKey(0))
    # Larger weights than the init's small last layer, so the means are O(1) and a wrong
    # normaliser or layer would show.
    noise = jax.random.split(jax.random.PRNGKey(1), 8)
    leaves, tree = jax.tree_util.tree_flatten(params["actor"])
    params["actor"] = jax.tree_util.tree_unflatten(
        tree, [x + 0.2 * jax.random.normal(noise[i % 8], x.shape) for i, x in enumerate(leaves)])
    params["actor_normalizer"] = update_normalizer(params["actor_normalizer"], jnp.asarray(obs))
    metadata = {"role": "prey", "iteration": 7, "env_steps": 448, "kind": "fused",
                "config": {"env": to_mapping(section)}, "sim_version": env.config.sim_version}
    return env, networks, params, metadata, obs


def test_the_onnx_policy_matches_jax_and_the_sidecar_states_the_contract(tmp_path, recorded):
    import onnxruntime

    env, networks, params, metadata, obs = recorded
    ckpt = tmp_path / "iter-00000007.prey.ckpt"
    digest = checkpoint.save(ckpt, {"params": params}, metadata)
    assert cli.main(["export", str(ckpt), "--format", "onnx", "--out", str(tmp_path / "out")]) == 0
    onnx_path, json_path = tmp_path / "out" / "iter-00000007.prey.onnx", tmp_path / "out" / "iter-00000007.prey.json"

    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"]
    got = session.run(["action_mean"], {"obs": obs})[0]
    want = np.asarray(networks.distribution(params, jnp.asarray(obs))[0])
    assert got.shape == (len(obs), env.action_size)
    assert np.abs(want).max() > 0.1  # a real signal, not near-zero outputs
    np.testing.assert_allclose(got, want, atol=1e-4, rtol=0)
    one = session.run(["action_mean"], {"obs": obs[:1]})[0]  # the batch axis is free
    np.testing.assert_allclose(one, want[:1], atol=1e-4, rtol=0)

    card = json.loads(json_path.read_text())
    assert card["format"] == export.FORMAT
    assert card["checkpoint"]["sha256"] == digest and card["checkpoint"]["role"] == "prey"
    assert card["onnx"]["sha256"] == hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    slots = card["observation"]["slots"]
    assert slots[0]["start"] == 0 and slots[-1]["stop"] == env.obs_size["actor"] == card["observation"]["shape"][1]
    assert all(a["stop"] == b["start"] for a, b in zip(slots, slots[1:]))
    by_name = {s["name"]: s for s in slots}
    # The role slot of the recorded prey observations is the one-hot the sidecar gives.
    role = obs[:, by_name["role"]["start"]:by_name["role"]["stop"]]
    np.testing.assert_array_equal(role, np.tile(card["observation"]["role_one_hot"], (len(obs), 1)))
    # The history's last frame is the current proprio frame (the first five slots).
    hist = card["observation"]["history"]
    h = obs[:, by_name["proprio_history"]["start"]:by_name["proprio_history"]["stop"]]
    np.testing.assert_allclose(h[:, -hist["frame_width"]:], obs[:, :hist["frame_width"]], atol=1e-6)
    assert card["control"]["rate_hz"] == pytest.approx(50.0)
    assert len(card["action"]["default_joint_pos_rad"]) == len(card["action"]["joints"]) == env.action_size
    assert card["action"]["pd"]["kp"] == pytest.approx(list(np.asarray(env.drive.kp)))


def test_export_refuses_what_it_cannot_write(tmp_path, recorded, capsys):
    env, networks, params, metadata, obs = recorded
    assert cli.main(["export", str(tmp_path / "missing.ckpt")]) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    assert cli.main(["export", str(junk)]) == 2
    assert "not a pounce checkpoint" in capsys.readouterr().err

    ckpt = tmp_path / "a.ckpt"
    checkpoint.save(ckpt, {"params": params}, metadata)
    assert cli.main(["export", str(ckpt), "--format", "tflite"]) == 2
    assert "known formats are onnx" in capsys.readouterr().err

    no_role = tmp_path / "no_role.ckpt"
    checkpoint.save(no_role, {"params": params}, {k: v for k, v in metadata.items() if k != "role"})
    assert cli.main(["export", str(no_role)]) == 2
    assert "names no role" in capsys.readouterr().err

    vision = tmp_path / "vision.ckpt"
    checkpoint.save(vision, {"params": params}, {**metadata, "config": {"env": to_mapping(EnvSection(obs="full_vision"))}})
    assert cli.main(["export", str(vision)]) == 2
    assert "estimator" in capsys.readouterr().err

    other = tmp_path / "other_game.ckpt"  # weights of another shape than its game's networks
    checkpoint.save(other, {"params": {"actor": {"params": {"log_std": jnp.zeros(3)}}, "actor_normalizer": params["actor_normalizer"]}},
                    metadata)
    assert cli.main(["export", str(other)]) == 2
    assert "does not match" in capsys.readouterr().err
