"""Card placement for one host with any number of GPUs (issue 11).

    python -m deploy.placement --cards 4 [--workers-per-card 2]   # prints the TOML to paste

Every card carries the same mix, so adding cards adds whole copies of the pipeline: actor-pool
workers on every card (round-robin), the predator learner data-parallel over the first half of
the cards and the prey learner over the second half (`learner.data_parallel`; with one card
both learners share it). Memory fractions split each card between the learner part and its
workers. `benchmarks/scaling.py` uses the same placement for 1, 2, 4, 8 cards.
"""

from __future__ import annotations

import argparse
import dataclasses


@dataclasses.dataclass(frozen=True)
class Placement:
    cards: int
    learner_predator: str  # CUDA_VISIBLE_DEVICES
    learner_prey: str
    actor_devices: tuple[str, ...]  # one per worker (the pool's round-robin list)
    learner_fraction: float  # XLA_PYTHON_CLIENT_MEM_FRACTION of each learner process
    worker_fraction: float  # of each actor worker
    data_parallel: bool

    @property
    def workers(self) -> int:
        return len(self.actor_devices)

    def toml(self) -> str:
        devices = ", ".join(f'"{d}"' for d in self.actor_devices)
        return "\n".join([
            "[deploy.devices]",
            f'learner_predator = "{self.learner_predator}"',
            f'learner_prey = "{self.learner_prey}"',
            "",
            "[deploy.memory_fraction]",
            f"learner = {self.learner_fraction}",
            f"actor_pool = {self.worker_fraction}",
            "",
            "[learner]",
            f"data_parallel = {'true' if self.data_parallel else 'false'}",
            "",
            "[actor_pool]",
            f"workers = {self.workers}",
            f"devices = [{devices}]",
        ])


def spread(cards: int, workers_per_card: int = 2, learner_share: float = 0.3, headroom: float = 0.05) -> Placement:
    """The placement of one host's `cards` GPUs (numbered 0 .. cards - 1)."""
    if cards < 1 or workers_per_card < 1:
        raise ValueError(f"need at least one card and one worker per card, got {cards} and {workers_per_card}")
    if not 0 < learner_share < 1 - headroom:
        raise ValueError(f"learner_share must be in (0, {1 - headroom}), got {learner_share}")
    ids = [str(c) for c in range(cards)]
    if cards == 1:
        predator = prey = "0"
        learner_fraction = learner_share / 2  # both learners on the one card
    else:
        half = cards // 2
        predator, prey = ",".join(ids[:half]), ",".join(ids[half:])
        learner_fraction = learner_share
    worker_fraction = round((1.0 - learner_share - headroom) / workers_per_card, 4)
    return Placement(
        cards=cards, learner_predator=predator, learner_prey=prey,
        actor_devices=tuple(ids[i % cards] for i in range(cards * workers_per_card)),
        learner_fraction=round(learner_fraction, 4), worker_fraction=worker_fraction,
        data_parallel="," in predator + prey,  # a learner with several cards splits its batch
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cards", type=int, required=True)
    parser.add_argument("--workers-per-card", type=int, default=2)
    args = parser.parse_args(argv)
    print(spread(args.cards, args.workers_per_card).toml())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
