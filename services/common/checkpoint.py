"""Learner checkpoints: one flax-msgpack file (never pickle) plus its sha256.

The learners write them; the actor pool and the evaluator read the acting part of league_db's
copies (`policy_params_from_blob`), so the format lives here, beside the other shared contracts.

A checkpoint holds params (actor, critic, both normalisers), optimiser state and counters, as a
msgpack map `{"format", "metadata", "state"}`. It is written atomically (temp file, fsync,
rename) with a `<file>.sha256` beside it; `load` recomputes the hash and refuses a file whose
bytes do not match, or whose structure does not fit the expected state, with a clear error.
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import pathlib
from typing import Any

import flax.serialization
import jax
import msgpack
import numpy as np

from services.common.files import write_atomic

FORMAT = "pounce-learner-checkpoint-v1"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, corrupted or does not match the expected state."""


def to_bytes(state: Any, metadata: dict[str, Any]) -> bytes:
    state_dict = flax.serialization.to_state_dict(jax.device_get(state))
    return flax.serialization.msgpack_serialize(
        {"format": FORMAT, "metadata": json.dumps(metadata, sort_keys=True), "state": state_dict}
    )


def policy_to_bytes(policy_params: Any, metadata: dict[str, Any]) -> bytes:
    """A league blob: only the acting part of a learner's state (`sim.networks.policy_params`),
    in the checkpoint format, which `policy_params_from_blob` reads like a whole checkpoint.
    The league plays its checkpoints and never resumes from them (a learner resumes from its
    own files), so the critic and the optimiser state stay local: 1.5 MB instead of 9.1 MB for
    a privileged Go2 policy."""
    return to_bytes({"params": policy_params}, {**metadata, "contents": "policy"})


def _restore(data: bytes) -> dict[str, Any]:
    try:
        raw = flax.serialization.msgpack_restore(data)
    except (msgpack.exceptions.ExtraData, ValueError, TypeError, KeyError) as err:
        raise CheckpointError(f"not a pounce checkpoint: {err}") from err
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"not a {FORMAT} file")
    return raw


def _shaped_like(target: Any, state_dict: Any, what: str) -> Any:
    try:
        state = flax.serialization.from_state_dict(target, state_dict)
    except (ValueError, KeyError, TypeError) as err:
        raise CheckpointError(f"checkpoint does not match {what}: {err}") from err
    for expected, got in zip(jax.tree_util.tree_leaves(target), jax.tree_util.tree_leaves(state)):
        if np.shape(expected) != np.shape(got):
            raise CheckpointError(f"checkpoint leaf of shape {np.shape(got)} where {np.shape(expected)} was expected")
    return state


def from_bytes(target: Any, data: bytes) -> tuple[Any, dict[str, Any]]:
    raw = _restore(data)
    return _shaped_like(target, raw.get("state"), "the expected state"), json.loads(raw["metadata"])


def metadata_of(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint file's metadata (its config, iteration, ...) without a target to shape its
    state by: what a reader needs to build that target."""
    return metadata_of_bytes(pathlib.Path(path).read_bytes())


def metadata_of_bytes(data: bytes) -> dict[str, Any]:
    return json.loads(_restore(data)["metadata"])


def policy_params_from_blob(template: Any, data: bytes) -> Any:
    """The acting part ({actor, actor_normalizer}) of a learner checkpoint's bytes, shaped like
    `template` (a role's `sim.networks.policy_params`). Raises CheckpointError on any mismatch."""
    raw = _restore(data)
    try:
        wanted = {name: raw["state"]["params"][name] for name in template}
    except (KeyError, TypeError) as err:
        raise CheckpointError(f"checkpoint holds no policy params: {err}") from err
    return _shaped_like(template, wanted, "the policy params template")


class PolicyCache:
    """League checkpoints' policy params, fetched from league_db once each and kept by blob
    sha256 (least recently used out first): the actor pool's opponents and the evaluator's
    matrix share it. A blob whose sha256 differs from the one the league named is refused."""

    def __init__(self, template: Any, size: int):
        self.template, self.size = template, size
        self.items: collections.OrderedDict[str, Any] = collections.OrderedDict()
        self.fetched = 0

    def get(self, league, checkpoint_id: str, sha256: str) -> Any:
        """-> the params of `checkpoint_id`; raises CheckpointError on a corrupt or foreign
        blob, and what `league.fetch_blob` raises when league_db cannot give it."""
        if sha256 in self.items:
            self.items.move_to_end(sha256)
            return self.items[sha256]
        blob = league.fetch_blob(checkpoint_id)
        if hashlib.sha256(blob).hexdigest() != sha256:
            raise CheckpointError(f"{checkpoint_id}: blob sha256 differs from the league's {sha256[:16]}...")
        params = policy_params_from_blob(self.template, blob)
        self.fetched += 1
        self.items[sha256] = params
        while len(self.items) > self.size:
            self.items.popitem(last=False)
        return params


def save(path: str | os.PathLike, state: Any, metadata: dict[str, Any]) -> str:
    """Writes the checkpoint and its .sha256; returns the hex sha256 of the file."""
    path = pathlib.Path(path)
    data = to_bytes(state, metadata)
    digest = hashlib.sha256(data).hexdigest()
    write_atomic(path, data)
    write_atomic(path.with_name(path.name + ".sha256"), f"{digest}  {path.name}\n".encode())
    return digest


def load(path: str | os.PathLike, target: Any) -> tuple[Any, dict[str, Any], str]:
    """-> (state shaped like `target`, metadata, sha256). Raises CheckpointError on any mismatch."""
    path = pathlib.Path(path)
    sidecar = path.with_name(path.name + ".sha256")
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    if not sidecar.is_file():
        raise CheckpointError(f"{path} has no {sidecar.name}: refusing an unverifiable checkpoint")
    data = path.read_bytes()
    expected = sidecar.read_text().split()[0] if sidecar.read_text().strip() else ""
    digest = hashlib.sha256(data).hexdigest()
    if digest != expected:
        raise CheckpointError(f"{path} is corrupted: sha256 {digest[:16]}... != recorded {expected[:16]}...")
    state, metadata = from_bytes(target, data)
    return state, metadata, digest


def complete(directory: str | os.PathLike, pattern: str = "*.ckpt") -> list[pathlib.Path]:
    """The complete checkpoints in `directory`, oldest first by name (names carry zero-padded
    iteration numbers). `save` writes the .sha256 last, so a file without one is a save that a
    crash cut short: it is left out (`load` still refuses such a file when it is named)."""
    return [f for f in sorted(pathlib.Path(directory).glob(pattern)) if f.with_name(f.name + ".sha256").is_file()]


def latest(directory: str | os.PathLike, pattern: str = "*.ckpt") -> pathlib.Path | None:
    """The newest complete checkpoint in `directory` (see `complete`): the one a restart resumes."""
    files = complete(directory, pattern)
    return files[-1] if files else None
