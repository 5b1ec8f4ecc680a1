"""[dashboard] of a profile, apart from the dashboard itself so that checking a profile (and the
GPU machine, where Rerun's wheel cannot go) never imports `rerun`."""

from __future__ import annotations

import dataclasses

from services.common.config import EnvSection, RunSection, load_toml
from services.common.zenoh_session import ZenohConfig


@dataclasses.dataclass(frozen=True)
class DashboardConfig:
    grpc_port: int = 9876
    web_port: int = 9090
    refresh_s: float = 5.0
    recordings_dir: str = "runs/{run}/recordings"
    run_dir: str = "runs/{run}"
    """Where the learners' and the evaluator's metrics.jsonl are (learner_<role>/, evaluator/)."""
    memory_limit: str = "25%"
    """The Rerun server's buffer for late-joining viewers."""


@dataclasses.dataclass(frozen=True)
class DashboardFile:
    run: RunSection = RunSection()
    zenoh: ZenohConfig = ZenohConfig()
    env: EnvSection = EnvSection()
    dashboard: DashboardConfig = DashboardConfig()


def load_dashboard_file(path, overrides=None) -> DashboardFile:
    return load_toml(DashboardFile, path, overrides, only=("run", "zenoh", "env", "dashboard"))
