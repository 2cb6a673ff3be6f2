"""Exporters of mitas episodes to other dataset formats (LeRobot v3.0)."""

from .lerobot import ExportResult, export_lerobot

__all__ = ["ExportResult", "export_lerobot"]
