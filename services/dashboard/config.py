"""The sections the dashboard reads from a profile, apart from the dashboard itself so that the
GPU machine (where Rerun's wheel cannot go) never imports `rerun`. [dashboard] itself
(`DashboardConfig`) lives in services/common/config.py, so that deploy/ can check it and print
the viewer's URL without importing anything under services/dashboard/."""

from __future__ import annotations

import dataclasses

from services.common.config import DashboardConfig, EnvSection, RunSection, load_sections
from services.common.zenoh_session import ZenohConfig


@dataclasses.dataclass(frozen=True)
class DashboardFile:
    run: RunSection = RunSection()
    zenoh: ZenohConfig = ZenohConfig()
    env: EnvSection = EnvSection()
    dashboard: DashboardConfig = DashboardConfig()


def load_dashboard_file(path, overrides=None) -> DashboardFile:
    return load_sections(DashboardFile, path, overrides)
