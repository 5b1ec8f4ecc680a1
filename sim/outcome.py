"""Episode outcomes: their codes, how each maps to PPO's terminated / truncated split, who won,
and how they are counted (the one place that knows; JAX-free)."""

import collections
import enum
from collections.abc import Mapping


class Outcome(enum.IntEnum):
    """How an episode ended (paper §3.2). `NONE` while it runs."""

    NONE = 0
    CAUGHT = 1  # predator wins: planar distance < capture radius
    SAFE_ZONE = 2  # prey wins: its base entered the safe zone
    TIMEOUT = 3  # prey wins: survived the whole episode
    PRED_FELL = 4  # locomotion failure, excluded from win rates
    PREY_FELL = 5  # locomotion failure, excluded from win rates


# One table: terminated outcomes end the MDP (no bootstrap); a timeout only truncates it
# (bootstrap from the value of the final state).
TERMINATED = (Outcome.CAUGHT, Outcome.SAFE_ZONE, Outcome.PRED_FELL, Outcome.PREY_FELL)
TRUNCATED = (Outcome.TIMEOUT,)
PREDATOR_WINS = (Outcome.CAUGHT,)
PREY_WINS = (Outcome.SAFE_ZONE, Outcome.TIMEOUT)
FALLS = (Outcome.PRED_FELL, Outcome.PREY_FELL)
DECIDED = PREDATOR_WINS + PREY_WINS  # what win rates count: every game result, no falls
# When several happen on one step the first in this order is the outcome: the game's events
# outrank falls, and a capture on the last step is a capture, not a timeout.
PRIORITY = (Outcome.CAUGHT, Outcome.SAFE_ZONE, Outcome.PRED_FELL, Outcome.PREY_FELL, Outcome.TIMEOUT)

# --- outcomes as counts: results, matrix cells, curriculum pools, log lines ---
# Every consumer counts outcomes under these names, in this column order (league_db's tables,
# the wire's result records, the matrix cells), and asks the functions below who won.

COLUMNS = tuple(o.name.lower() for o in Outcome if o is not Outcome.NONE)
CODES = {o.name.lower(): int(o) for o in Outcome if o is not Outcome.NONE}
NAMES = {code: name for name, code in CODES.items()}


def _names(outcomes) -> tuple[str, ...]:
    return tuple(o.name.lower() for o in outcomes)


def _get(counts, name: str):
    return counts[name] if isinstance(counts, Mapping) else getattr(counts, name)


def predator_wins(counts) -> int:
    """Games the predator won, of a mapping name -> count (or a `Cell`)."""
    return sum(_get(counts, n) for n in _names(PREDATOR_WINS))


def prey_wins(counts) -> int:
    return sum(_get(counts, n) for n in _names(PREY_WINS))


def decided(counts) -> int:
    """Game results: every episode that did not end in a fall."""
    return sum(_get(counts, n) for n in _names(DECIDED))


def falls(counts) -> int:
    return sum(_get(counts, n) for n in _names(FALLS))


def wins_of(role: str, counts) -> int:
    return predator_wins(counts) if role == "predator" else prey_wins(counts)


def prey_win_rate(counts) -> float | None:
    """Prey wins over decided games (falls excluded); None without a decided game."""
    n = decided(counts)
    return prey_wins(counts) / n if n else None


def winner(outcome: int) -> str | None:
    """The role an episode's outcome code is a win for (None: a fall, or still running)."""
    if outcome in PREDATOR_WINS:
        return "predator"
    if outcome in PREY_WINS:
        return "prey"
    return None


def count(outcome, finished=None) -> dict[str, int]:
    """Outcome codes of a batch of episodes (array-like; `finished`: which of them count) ->
    name -> count, in COLUMNS order."""
    import numpy as np

    outcome = np.asarray(outcome)
    mask = np.ones(outcome.shape, bool) if finished is None else np.asarray(finished, bool)
    return {name: int(np.sum(mask & (outcome == code))) for name, code in CODES.items()}


# A win-rate matrix cell, as league_db's `matrix` answers it: both checkpoints, the outcome
# counts in COLUMNS order and all episodes. A tuple, so it travels as the same msgpack list.
Cell = collections.namedtuple("Cell", ["predator", "prey", *COLUMNS, "episodes"])


def cells(rows) -> list:
    """league_db matrix rows (lists) -> Cells; refuses a row of another width."""
    out = []
    for row in rows:
        if len(row) != len(Cell._fields):
            raise ValueError(f"a matrix cell has {len(Cell._fields)} fields ({', '.join(Cell._fields)}), got {len(row)}")
        out.append(Cell(*row))
    return out
