"""Episode outcome codes and how each maps to PPO's terminated / truncated split."""

import enum


class Outcome(enum.IntEnum):
    """How an episode ended (paper §3.2). `NONE` while it runs."""

    NONE = 0
    CAUGHT = 1  # predator wins: planar distance < capture radius
    SAFE_ZONE = 2  # prey wins: its base entered the safe zone
    TIMEOUT = 3  # prey wins: survived the whole episode
    PRED_FELL = 4  # locomotion failure, excluded from win rates
    PREY_FELL = 5  # locomotion failure, excluded from win rates


# The outcome names in their column order: results, matrix cells and counts store them so.
COLUMNS = tuple(o.name.lower() for o in Outcome if o is not Outcome.NONE)

# One table: terminated outcomes end the MDP (no bootstrap); a timeout only truncates it
# (bootstrap from the value of the final state).
TERMINATED = (Outcome.CAUGHT, Outcome.SAFE_ZONE, Outcome.PRED_FELL, Outcome.PREY_FELL)
TRUNCATED = (Outcome.TIMEOUT,)
PREY_WINS = (Outcome.SAFE_ZONE, Outcome.TIMEOUT)
FALLS = (Outcome.PRED_FELL, Outcome.PREY_FELL)
DECIDED = (Outcome.CAUGHT, Outcome.SAFE_ZONE, Outcome.TIMEOUT)  # what win rates count: all but falls
# When several happen on one step the first in this order is the outcome: the game's events
# outrank falls, and a capture on the last step is a capture, not a timeout.
PRIORITY = (Outcome.CAUGHT, Outcome.SAFE_ZONE, Outcome.PRED_FELL, Outcome.PREY_FELL, Outcome.TIMEOUT)
