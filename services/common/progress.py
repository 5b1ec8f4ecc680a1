"""Milestones a service reaches while it warms up (compiling, waiting for params, its first
checkpoint, the evaluator's first rounds), logged with one tag so that the supervisor can echo
them in the `deploy/up` terminal. Standard-library only: deploy/ imports it."""

from __future__ import annotations

import logging

TAG = "progress: "


def progress(logger: logging.Logger, message: str, *args) -> None:
    """Log one milestone (`logger.info` with the tag the supervisor looks for)."""
    logger.info(TAG + message, *args)


def milestones(text: str) -> list[str]:
    """The milestones in a chunk of log text (whole lines), tag removed."""
    return [line.split(TAG, 1)[1].strip() for line in text.splitlines() if TAG in line]
