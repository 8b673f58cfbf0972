"""Forged datasets in other projects' formats: ``export_lerobot`` (LeRobot v3.0)."""

from tracegen.export.lerobot import ExportSummary, LeRobotExportConfig, export_lerobot, read_lerobot_traces

__all__ = ["ExportSummary", "LeRobotExportConfig", "export_lerobot", "read_lerobot_traces"]
